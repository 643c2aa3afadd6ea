"""Open mocap-to-body pipeline: the core (CLI, config, body model, marker sets, runner)."""

__version__ = "0.1.0"

__all__ = ["__version__"]
