"""Files written whole or not at all: the bytes go to a temporary file beside the target, are
synced, and replace the target in one rename. A reader never sees half a file, and a write that
fails (a full disk, an interrupt) leaves the earlier file as it was and no temporary behind."""

import json
import os
from pathlib import Path
from typing import Callable


def atomic_write(path, write: Callable[[Path], object], suffix: str = ".tmp"):
    """`write(tmp)` fills a temporary file (its name ends with `suffix`: np.savez wants ".npz"),
    which then replaces `path`; -> what `write` returned."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}{suffix}")
    try:
        result = write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return result
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def write_text_atomic(path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def write_json_atomic(path, payload) -> None:
    write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=True))


def read_jsonl(path) -> list:
    """The rows (dicts) of a JSON-lines file, [] when there is none. A row cut short by a kill in
    the middle of its append (only ever the last) is left out: whoever resumes recomputes it."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows
