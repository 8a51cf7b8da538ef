"""Load a script under tools/ (or a study's under research/tools/) as a module,
for the tests that run its main()."""
import importlib
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_tool(name: str):
    if (ROOT / "tools" / f"{name}.py").is_file():
        return importlib.import_module(f"tools.{name}")
    path = ROOT / "research" / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
