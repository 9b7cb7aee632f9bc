"""The package version (one place: `can-hil --version` and `can_hil.__version__`)."""

__version__ = "0.1.0"
