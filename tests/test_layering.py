"""The package's imports: no circle between modules, and no import from a lower layer to a
higher one.  The imports are read from the source (ast), function-level ones included, so
a lazy import counts as much as one at the top of a module.

Layers, lowest first (a module imports only from its own layer or a lower one):

    errors, jsonsafe, version, jit  <  model  <  can  <  control  <  sim  <  design  <  firmware
    <  emulator  <  sweep  <  commands  <  cli  <  the package itself (the public API)

and inside design/: the plumbing (its top-level modules and solver/) < certify/ < synthesis/.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = "can_hil"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "jsonsafe", "version", "jit"),
    ("model",),
    ("can",),
    ("control",),
    ("sim",),
    ("design",),
    ("firmware",),
    ("emulator",),
    ("sweep",),
    ("commands",),
    ("cli", "__main__"),
    ("",),  # can_hil/__init__.py: the public API over all of it
)
RANK = {name: i for i, names in enumerate(LAYERS) for name in names}
DESIGN_ROOMS = {"certify": 1, "synthesis": 2}  # anything else in design/: 0 (plumbing)


def modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for p in (SRC / PKG).rglob("*.py"):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (`from a import b` counts as a.b when b
    is a module, else as a)."""
    edges: dict[str, set[str]] = {}
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    found.add(sub if sub in mods else target)
        edges[name] = {t for t in found if t in mods and t != name}
    return edges


def layer(mod: str) -> tuple[int, int]:
    """(package layer, room inside design/) of a module."""
    parts = mod.split(".")
    top = parts[1] if len(parts) > 1 else ""
    room = DESIGN_ROOMS.get(parts[2], 0) if top == "design" and len(parts) > 2 else 0
    return RANK[top], room


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_every_package_has_a_layer() -> None:
    tops = {m.split(".")[1] if "." in m else "" for m in modules()}
    assert tops <= set(RANK), f"place these in LAYERS: {sorted(tops - set(RANK))}"


def test_no_import_circle() -> None:
    found = cycles(imports(modules()))
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


def test_no_upward_import() -> None:
    bad = [
        f"{m} -> {t}"
        for m, ts in sorted(imports(modules()).items())
        for t in sorted(ts)
        if layer(t) > layer(m)
    ]
    assert not bad, "imports from a lower layer to a higher one:\n" + "\n".join(bad)


def test_the_checks_see_a_circle_and_an_upward_import() -> None:
    """The checks themselves: a made-up circle and an upward edge are reported."""
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    assert layer("can_hil.model.plant") < layer("can_hil.sim.simulate")
    assert layer("can_hil.design.certify.theorem1") < layer("can_hil.design.synthesis.comfort")
    assert layer("can_hil.design.solver.sdp") < layer("can_hil.design.certify.theorem1")
    edges = imports(modules())
    assert "can_hil.model.plant" in edges["can_hil.sim.simulate"]  # the parser sees imports
