"""The warm runner (tests/warm.py) runs a command as a fresh ``python script ...`` process
would: the same exit status, stdout, stderr, working directory, argv, environment, ``__name__``
and first ``sys.path`` entry, a single thread at the start, and the real stage scripts refuse
bad params with the same line either way."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import warm

REPO_ROOT = Path(__file__).resolve().parents[2]

PROBE = '''
import json, os, sys
server = sys.modules.get("warm")  # imported by the warm server, last of its preloads
print(json.dumps({"name": __name__, "cwd": os.getcwd(), "argv": sys.argv[1:],
                  "path0": sys.path[0], "env": dict(os.environ),
                  "server_threads": getattr(server, "THREADS_AT_IMPORT", None),
                  "torch": "torch" in sys.modules}))
print("to stderr", file=sys.stderr)
'''


def _both(argv: list[str], cwd: Path, env: dict[str, str]):
    cold = subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)
    return cold, warm.run(argv, cwd=cwd, env=env)


def test_probe_sees_what_a_fresh_interpreter_sees(tmp_path: Path) -> None:
    import json

    script = tmp_path / "scripts" / "probe.py"
    script.parent.mkdir()
    script.write_text(PROBE)
    work = tmp_path / "work"
    work.mkdir()
    env = {"PATH": "/usr/bin:/bin", "UAM_PROBE": "x y", "PYTHONHASHSEED": "0"}
    cold, hot = _both([str(script), "--a", "b c"], work, env)
    assert cold.returncode == hot.returncode == 0, (cold.stderr, hot.stderr)
    assert cold.stderr == hot.stderr == "to stderr\n"
    got_cold, got_warm = json.loads(cold.stdout), json.loads(hot.stdout)
    assert got_warm["torch"] and not got_cold["torch"]  # the warm child did start warm
    assert got_warm["server_threads"] == 1, "the server ran threads when it forked"
    for key in ("name", "cwd", "argv", "path0"):
        assert got_warm[key] == got_cold[key], key
    assert got_warm["name"] == "__main__" and got_warm["argv"] == ["--a", "b c"]
    assert got_warm["cwd"] == str(work) and got_warm["path0"] == str(script.parent)
    # the interpreter may add its own variables (LC_CTYPE); the given ones are all there
    assert {k: got_warm["env"][k] for k in env} == env
    assert set(got_warm["env"]) - set(env) <= set(got_cold["env"]) - set(env)


@pytest.mark.parametrize("body, status", [
    ("import sys; sys.exit(3)", 3),
    ("import sys; sys.exit('refused: because')", 1),
    ("raise ValueError('boom')", 1),
    ("print('fine')", 0),
    ("import sys; print('out'); sys.stdout.flush(); sys.exit(None)", 0),
])
def test_exit_status_and_streams_match_a_fresh_interpreter(tmp_path: Path, body: str,
                                                           status: int) -> None:
    script = tmp_path / "s.py"
    script.write_text(body + "\n")
    cold, hot = _both([str(script)], tmp_path, {"PATH": "/usr/bin:/bin"})
    assert cold.returncode == hot.returncode == status
    assert hot.stdout == cold.stdout
    # a traceback names the same frames and the same last line
    assert hot.stderr.splitlines()[-1:] == cold.stderr.splitlines()[-1:]
    assert ("Traceback" in hot.stderr) == ("Traceback" in cold.stderr)


def test_a_stage_refuses_bad_params_with_the_same_line_either_way(tmp_path: Path,
                                                                   subprocess_env) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("base: {seed: 1, dt_s: 0.005}\nmodel: {hidden: [8, -8]}\n")
    argv = [str(REPO_ROOT / "stages" / "train_pinn.py"), "--params", str(params), "--data-dir",
            str(tmp_path / "data"), "--out-dir", str(tmp_path / "out"), "--reports-dir",
            str(tmp_path / "reports")]
    env = subprocess_env(MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}")
    cold, hot = _both(argv, tmp_path, env)
    assert cold.returncode == hot.returncode == 2, (cold.stderr, hot.stderr)
    assert hot.stderr == cold.stderr and "model.hidden" in hot.stderr, hot.stderr
    assert hot.stdout == cold.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]
