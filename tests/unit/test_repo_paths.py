"""A user who clones the repository has only the repository: no tracked file may point to a
path outside it (the lead's design guide and the paper's text are not part of it)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: A relative path that climbs out of the repository's top (``../x`` from a top-level file),
#: or the lead's guide and paper by name.
OUTSIDE = re.compile(r"(?<![\w./])\.\./(?!\.)[\w-]+|\bDESIGN\.md\b|\bPAPER\.md\b")


def outside_refs(text: str) -> list[str]:
    """The references in ``text`` to paths outside the repository."""
    return [m.group(0) for m in OUTSIDE.finditer(text)]


def tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    out = []
    for name in names:
        path = ROOT / name
        if path.suffix in {".png", ".lock"} or not path.is_file():
            continue
        try:
            path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        out.append(path)
    return out


def test_the_check_finds_outside_paths() -> None:
    up = ".." + "/"  # spelled apart so that this file itself names no outside path
    assert outside_refs(f"see `{up}shared/DESIGN.md` and {up}data") == [
        f"{up}shared", "DESIGN.md", f"{up}data"]
    assert outside_refs("docs/design.md, ``..`` and a/../b and ./x") == []


def test_no_tracked_file_points_outside_the_repository() -> None:
    bad = {}
    for path in tracked_text_files():
        if path == Path(__file__):
            continue
        refs = outside_refs(path.read_text(encoding="utf-8"))
        if refs:
            bad[path.relative_to(ROOT).as_posix()] = refs
    assert not bad, f"point these at docs/ instead: {bad}"
