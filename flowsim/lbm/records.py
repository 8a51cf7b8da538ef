"""The LBM studies' JSON records (``research/tools/lbm_*.py --out FILE``, kept in
``research/lbm/``): written whole or not at all, so that a study stopped while
writing its record leaves the record it replaces in place."""
from __future__ import annotations

import json
import os
from pathlib import Path


def write_record(res: dict, out: str | os.PathLike | None) -> str:
    """``res`` as indented JSON text; written to ``out`` (when given) through
    a temporary file beside it and one rename."""
    text = json.dumps(res, indent=1)
    if out:
        path = Path(out)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(text + "\n")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return text
