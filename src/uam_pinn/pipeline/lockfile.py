"""dvc.lock's last complete copy, and its repair after DVC was killed while writing it.

DVC (3.x) rewrites dvc.lock in place after each stage (``open(path, "w+")`` in
``dvc/utils/serialize/_common.py``), so a ``dvc repro`` killed in that moment leaves a prefix
of the file. DVC reads most prefixes as a lock whose later entries are missing (those stages
then rerun), but it refuses some ("'./dvc.lock' validation failed"), and then no DVC command
runs at all.

So every stage, when DVC starts it, copies dvc.lock as DVC last wrote it (complete: DVC
finished that write before starting the stage) to ``.dvc/tmp/uam-pinn/dvc.lock.last-good``
(``keep_last_good``, called by ``pipeline.stage.run_cli``). After a killed run,
``python -m uam_pinn.pipeline.lockfile`` puts that copy back if DVC refuses dvc.lock (and
removes dvc.lock if there is no copy); it leaves a lock DVC accepts alone. Any lock DVC accepts
is a safe start: DVC checks each entry against the files on disk and reruns the stages whose
entries do not match, so the restored copy costs at most the stage that had just finished.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from uam_pinn.io import atomic_path

LOCK = "dvc.lock"
#: Where the copy goes, relative to the repository root (DVC's own scratch folder, ignored by
#: git and by DVC).
BACKUP = Path(".dvc/tmp/uam-pinn/dvc.lock.last-good")
#: Where a refused dvc.lock is moved for inspection.
REFUSED = Path(".dvc/tmp/uam-pinn/dvc.lock.refused")


def keep_last_good(environ: dict[str, str] | None = None) -> Path | None:
    """Copy dvc.lock to ``BACKUP`` when DVC runs this process as a stage (DVC sets
    ``DVC_ROOT`` and ``DVC_STAGE``); returns the copy's path, or None (not under DVC, no
    dvc.lock yet, or the copy could not be written: never fails the stage)."""
    env = os.environ if environ is None else environ
    if not (env.get("DVC_STAGE") and env.get("DVC_ROOT")):
        return None
    root = Path(env["DVC_ROOT"])
    try:
        data = (root / LOCK).read_bytes()
        with atomic_path(root / BACKUP) as tmp:
            tmp.write_bytes(data)
    except OSError:
        return None
    return root / BACKUP


def refusal(path: Path) -> str | None:
    """Why DVC refuses the lock file at ``path`` (its first line), or None if DVC accepts it
    (checked with DVC's own loader and lock schema)."""
    from dvc.exceptions import DvcException
    from dvc.schema import COMPILED_LOCKFILE_SCHEMA
    from dvc.utils import strictyaml

    try:
        strictyaml.load(str(path), COMPILED_LOCKFILE_SCHEMA)
    except DvcException as err:
        return (str(err).strip().splitlines() or [type(err).__name__])[0]
    return None


def repair(root: Path) -> str:
    """Make ``root``'s dvc.lock one DVC accepts; returns what was done, one line."""
    lock, backup = root / LOCK, root / BACKUP
    if not lock.is_file():
        return f"{lock}: not there; nothing to repair (dvc repro runs every stage)"
    why = refusal(lock)
    if why is None:
        return f"{lock}: DVC accepts it; left as it is"
    (root / REFUSED).parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(lock, root / REFUSED)
    if backup.is_file() and refusal(backup) is None:
        with atomic_path(lock) as tmp:
            shutil.copyfile(backup, tmp)
        return (f"{lock}: DVC refused it ({why}); put back the copy saved when the last stage "
                f"started; dvc repro reruns what no longer matches (refused file kept in "
                f"{REFUSED})")
    lock.unlink()
    return (f"{lock}: DVC refused it ({why}) and no saved copy is usable; removed it, so dvc "
            f"repro reruns every stage (refused file kept in {REFUSED})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m uam_pinn.pipeline.lockfile",
        description="After a killed dvc repro: if DVC refuses dvc.lock, put back the copy the "
                    "last stage saved. Run it while no DVC command runs.")
    parser.add_argument("--root", type=Path, default=Path("."), help="repository root")
    args = parser.parse_args(argv)
    if not (args.root / ".dvc").is_dir():
        print(f"error: {args.root}: not a DVC repository (no .dvc folder)", file=sys.stderr)
        return 2
    print(repair(args.root))
    return 0


if __name__ == "__main__":
    sys.exit(main())
