"""Generated code: never edit by hand; regenerate with ``python -m proto.generate``."""
