"""What a run directory holds, written and read one way: JSON records and JSONL metrics (the beginning of
the run-directory module; checkpoints and version records still live with their jobs)."""
from __future__ import annotations

import json
from pathlib import Path


def write_json(path: str | Path, obj, default=None) -> None:
    """``obj`` as indented JSON at ``path`` (``default``: json.dump's, for values JSON lacks)."""
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, default=default)


def write_jsonl(path: Path, rows: list) -> None:
    """The rows as JSON lines, replacing ``path`` at once (a crash mid-write leaves the previous file)."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    tmp.replace(path)


def read_jsonl(path: str | Path, drop: tuple = ()) -> list:
    """The rows of a JSONL file (blank lines skipped), without the keys in ``drop`` (e.g. wall-clock times,
    which no two runs share)."""
    rows = [json.loads(x) for x in Path(path).read_text().splitlines() if x.strip()]
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]
