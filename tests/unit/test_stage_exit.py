"""``pipeline.stage.exit_process``: a stage process ends without the interpreter's teardown,
but with everything an exit must do (threads joined, atexit handlers, finalizers, stdio)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = '''
import atexit, sys, threading, time, weakref
from pathlib import Path
from uam_pinn.pipeline.stage import exit_process

out = Path(sys.argv[1])

class Teardown:
    def __init__(self, path):
        self.path = path

    def __del__(self, _open=open):  # the teardown has cleared the builtins' names by then
        with _open(self.path, "w") as f:
            f.write("ran")

KEEP = Teardown(str(out / "teardown"))  # a module global: only the interpreter's teardown deletes it

class Thing:
    pass

thing = Thing()
weakref.finalize(thing, lambda: (out / "finalizer").write_text("ran"))
atexit.register(lambda: (out / "atexit").write_text("ran"))

def late():
    time.sleep(0.3)
    (out / "thread").write_text("ran")

threading.Thread(target=late).start()  # not a daemon: an exit waits for it
sys.stdout.write("buffered, no newline")
sys.stderr.write("to stderr")
if sys.argv[2] == "trace":
    sys.settrace(lambda *a: None)
exit_process(3)
'''


@pytest.mark.parametrize("mode", ["plain", "trace"])
def test_exit_process_keeps_what_an_exit_does_and_skips_the_teardown(tmp_path: Path,
                                                                     mode: str) -> None:
    script = tmp_path / "stage.py"
    script.write_text(SCRIPT)
    res = subprocess.run([sys.executable, str(script), str(tmp_path), mode],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 3, res.stderr
    assert res.stdout == "buffered, no newline" and res.stderr.endswith("to stderr")
    for name in ("atexit", "finalizer", "thread"):
        assert (tmp_path / name).read_text() == "ran", name
    # the point of it: the module teardown is skipped, except under a tracer or profiler
    # (they report at the teardown), where it is a plain sys.exit
    assert (tmp_path / "teardown").exists() is (mode == "trace")
