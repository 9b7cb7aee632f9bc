"""A campaign on Dask: batches of runs as tasks, one Parquet file per finished batch.

The driver (the `can-hil sweep` process) submits batches (a few per worker
in flight, so memory does not grow with the campaign), writes each finished
batch to OUT/rows/part-NNNNNN.parquet (written to a temporary name, then
renamed: a killed campaign leaves only whole files) and advances one progress
bar over all runs.  `resume=True` skips the batches whose file exists; the
campaign record OUT/campaign.json ties the folder to the sweep file's digest.

Without a scheduler address (argument or Dask's `scheduler-address`
configuration) an embedded LocalCluster runs one single-threaded worker
process per CPU, bound to 127.0.0.1.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_hil.control.controller import Controller
from can_hil.errors import InputError
from can_hil.sweep.spec import SweepSpec, load_controllers

RECORD = "campaign.json"
ROWS = "rows"

#: Parquet columns: (name, pyarrow type name), in order.  aw_rms_mps2: ISO 2631-1
#: Wk-weighted r.m.s. body acceleration a_w (m/s^2, sim/wk.py); beside it the additional
#: methods of ISO 2631-1 6.3 on the same weighted signal (sim.wk.iso2631_values): crest
#: factor (1), MTVV (m/s^2, tau = 1 s), VDV (m/s^1.75) and the ratios MTVV / a_w and
#: VDV / (a_w T^(1/4)) (1; null when a_w = 0).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("run_id", "int64"),
    ("controller", "string"),
    ("road_type", "string"),
    ("road_class", "string"),
    ("speed_kmh", "float64"),
    ("fault", "string"),
    ("delay", "string"),
    ("tau_m_s", "float64"),
    ("tau_M_s", "float64"),
    ("repetition", "int64"),
    ("seed", "int64"),
    ("rms_accel_mps2", "float64"),
    ("aw_rms_mps2", "float64"),
    ("crest_factor", "float64"),
    ("mtvv_mps2", "float64"),
    ("vdv_mps175", "float64"),
    ("mtvv_aw_ratio", "float64"),
    ("vdv_aw_ratio", "float64"),
    ("peak_accel_mps2", "float64"),
    ("sampled", "int64"),
    ("transmitted", "int64"),
    ("transmission_rate", "float64"),
    ("max_suspension_deflection_m", "float64"),
    ("deflection_within_zmax", "bool"),
    ("max_normalized_tyre_load", "float64"),
    ("max_actuator_force_n", "float64"),
    ("rms_actuator_force_n", "float64"),
    ("missing_history", "int64"),
    ("scenario", "string"),
    ("scenario_source", "string"),
    ("road", "string"),
    ("duration_s", "float64"),
    ("step_s", "float64"),
)


def run_batch(spec: SweepSpec, ctrl: Controller | None, start: int, end: int) -> dict[str, list]:
    """Runs start .. end - 1 of the campaign (one controller) as one batch: columns of rows."""
    from can_hil.control.network import network_bounds
    from can_hil.sim.batch import simulate_batch

    rows = [spec.run_inputs(r) for r in range(start, end)]
    scs = [spec.scenario(inp) for inp in rows]
    br = simulate_batch(scs, ctrl)
    for inp, sc, m, miss in zip(rows, scs, br.summaries(), br.missing_history, strict=True):
        inp.update(m)
        inp["missing_history"] = int(miss)
        if ctrl is not None:
            _, inp["tau_m_s"], inp["tau_M_s"] = network_bounds(sc, ctrl)
        prov = sc.provenance()
        for k in ("scenario", "scenario_source", "road", "duration_s", "step_s"):
            inp[k] = prov[k]
    return {name: [r[name] for r in rows] for name, _ in COLUMNS}


def schema():
    import pyarrow as pa

    types = {
        "int64": pa.int64(),
        "float64": pa.float64(),
        "string": pa.string(),
        "bool": pa.bool_(),
    }
    return pa.schema([(n, types[t]) for n, t in COLUMNS])


def part_path(out: Path, index: int) -> Path:
    return out / ROWS / f"part-{index:06d}.parquet"


def write_part(out: Path, index: int, cols: dict[str, list]) -> None:
    """One batch's rows, atomically (temporary file, then rename)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(cols, schema=schema())
    final = part_path(out, index)
    tmp = final.with_suffix(".tmp")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, final)
    except BaseException:  # Ctrl-C in the middle of a write: no half-written file stays
        tmp.unlink(missing_ok=True)
        raise


def read_rows(out: Path):
    """Every finished row of the campaign in OUT as a pyarrow Table, sorted by run_id."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = sorted((out / ROWS).glob("part-*.parquet"))
    if not parts:
        return schema().empty_table()
    t = pa.concat_tables([pq.read_table(p, schema=schema()) for p in parts])
    return t.sort_by("run_id")


def prepare(spec: SweepSpec, out: Path, resume: bool) -> set[int]:
    """Check OUT against the campaign (nothing is written); the batch indices already done."""
    rec = out / RECORD
    if rec.exists():
        if not resume:
            raise InputError(f"{out} holds a campaign already: add --resume or pick another --out")
        old = json.loads(rec.read_text())
        if old.get("digest") != spec.digest:
            raise InputError(f"{out} holds a different sweep (digest {old.get('digest')})")
    elif out.exists() and any(out.iterdir()):
        raise InputError(f"{out} exists and is not a campaign folder")
    n = len(spec.batches())
    done = {int(p.stem.split("-")[1]) for p in (out / ROWS).glob("part-*.parquet")}
    return {i for i in done if i < n}


def write_record(spec: SweepSpec, out: Path) -> None:
    (out / ROWS).mkdir(parents=True, exist_ok=True)
    rec = {
        "format": "can-hil-sweep",
        "version": 1,
        "sweep": spec.source,
        "name": spec.name,
        "digest": spec.digest,
        "runs": spec.n_runs,
        "batches": len(spec.batches()),
        "batch_size": spec.batch_size,
        "seed": spec.seed,
    }
    tmp = out / (RECORD + ".tmp")
    tmp.write_text(json.dumps(rec, indent=2) + "\n")
    os.replace(tmp, out / RECORD)


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A distributed.Client: on `scheduler` (or Dask's configured scheduler-address), else
    on an embedded LocalCluster of `workers` (default: CPUs) single-threaded processes."""
    import dask
    from distributed import Client, LocalCluster

    addr = scheduler or dask.config.get("scheduler-address", None)
    if addr:
        try:
            client = Client(addr, timeout="5s")
        except (OSError, TimeoutError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(f"cannot reach the Dask scheduler at {addr}: {msg}") from None
        try:
            yield client
        finally:
            client.close()
        return
    env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    # no statistical profiler in the workers (it serves only the dashboard, which is
    # off): their other threads took 6-7 % of a worker's CPU with it, 4-5 % without
    with (
        dask.config.set({"distributed.worker.profile.enabled": False}),
        LocalCluster(
            n_workers=workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            env=env,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


@dataclass
class Outcome:
    runs: int  # runs in the campaign
    done: int  # runs with rows in OUT after this call
    new: int  # runs computed by this call
    interrupted: bool


def run(
    spec: SweepSpec,
    out: Path,
    client: Any,
    resume: bool = False,
    progress: bool = True,
    on_part: Callable[[int], None] | None = None,
) -> Outcome:
    """Run every batch not yet in OUT on `client`; Ctrl-C stops and keeps the finished ones."""
    from distributed import as_completed
    from tqdm import tqdm

    done = prepare(spec, out, resume)
    ctrls = load_controllers(spec)
    write_record(spec, out)
    batches = spec.batches()
    todo = [i for i in range(len(batches)) if i not in done]
    done_runs = sum(batches[i][1] - batches[i][0] for i in done)
    nthreads = sum(client.nthreads().values()) or 1
    window = 2 * nthreads + 1
    bar = tqdm(
        total=spec.n_runs,
        initial=done_runs,
        unit="run",
        desc=f"sweep {spec.name}",
        file=sys.stderr,
        disable=not progress,
        mininterval=0.5,
        smoothing=0.05,
    )
    new = 0
    pending = iter(todo)
    futures: dict[Any, int] = {}

    def submit(ac: Any | None = None) -> None:
        i = next(pending, None)
        if i is None:
            return
        a, b = batches[i]
        f = client.submit(
            run_batch,
            spec,
            ctrls[spec.controllers[spec._index(a)[0]]],
            a,
            b,
            pure=False,
            key=f"can-hil-sweep-{spec.digest[:12]}-{i}",
        )
        futures[f] = i
        if ac is not None:
            ac.add(f)

    interrupted = False
    try:
        for _ in range(window):
            submit()
        ac = as_completed(list(futures))
        for f in ac:
            i = futures.pop(f)
            write_part(out, i, f.result())
            a, b = batches[i]
            new += b - a
            bar.update(b - a)
            if on_part is not None:
                on_part(i)
            submit(ac)
    except KeyboardInterrupt:
        interrupted = True
        client.cancel(list(futures))
    finally:
        bar.close()
    return Outcome(spec.n_runs, done_runs + new, new, interrupted)
