"""The benchmarks and the user's tools. Run them from the repository root,
with the project installed: ``python -m tools.<name> --help`` (or
``python tools/<name>.py`` for those that use no other tool)."""
