"""Security (issue 8): model files load without unpickling code, servers bind to loopback, and
committed reports hold no secret and no absolute path of the author's machine.

1. Loaders: a static check of every ``torch.load`` / ``np.load`` / pickle-family call in src/
   and stages/, and a behavioural one: model, baseline and checkpoint files replaced by
   payloads that create a marker file when unpickled are refused, and the marker never appears.
   Each payload is first shown to work against an unsafe loader, so the test can fail.
2. Every documented ``mlflow ui`` / ``mlflow server`` / ``mlflow models serve`` command line and
   every server the code starts binds 127.0.0.1.
3. Every git-tracked file under reports/ is free of absolute paths and secret-looking strings.
"""

from __future__ import annotations

import ast
import json
import os
import pickle
import re
import subprocess
import zlib
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]


# =========================================================================== 1. loaders
def _py_files(*dirs: str) -> list[Path]:
    return sorted(p for d in dirs for p in (REPO / d).rglob("*.py") if ".venv" not in p.parts)


def _dotted(node: ast.AST) -> str:
    """``torch.load`` for ``torch.load(...)``'s func, '' for anything not a plain name chain."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return ""


def _kw(call: ast.Call, name: str) -> ast.AST | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def _is_const(node: ast.AST | None, value: Any) -> bool:
    return isinstance(node, ast.Constant) and node.value is value


#: Modules whose loaders run code by design; none may be imported by the package or stages.
PICKLE_MODULES = {"pickle", "cPickle", "_pickle", "cloudpickle", "dill", "joblib", "shelve",
                  "marshal", "jsonpickle"}


def unsafe_loads(source: str, filename: str = "<src>") -> list[str]:
    """Every call in ``source`` that may unpickle or construct arbitrary objects."""
    found: list[str] = []
    for node in ast.walk(ast.parse(source, filename)):
        where = f"{filename}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [
                node.module or ""]
            for n in names:
                if n.split(".")[0] in PICKLE_MODULES:
                    found.append(f"{where}: imports {n}")
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func)
        leaf = name.rsplit(".", 1)[-1]
        if name in ("torch.load",) and not _is_const(_kw(node, "weights_only"), True):
            found.append(f"{where}: torch.load without weights_only=True")
        elif name in ("np.load", "numpy.load") and _kw(node, "allow_pickle") is not None \
                and not _is_const(_kw(node, "allow_pickle"), False):
            found.append(f"{where}: np.load with allow_pickle other than False")
        elif leaf in ("read_pickle", "unsafe_load", "full_load", "load_all", "unsafe_load_all") \
                and name.split(".")[0] in ("pd", "pandas", "yaml"):
            found.append(f"{where}: {name}")
        elif name == "yaml.load" and not _safe_yaml_loader(node, filename):
            found.append(f"{where}: yaml.load without a SafeLoader")
        elif name in ("mlflow.pyfunc.load_model", "mlflow.pytorch.load_model",
                      "mlflow.sklearn.load_model"):
            found.append(f"{where}: {name} (cloudpickle)")
    return found


def _safe_yaml_loader(call: ast.Call, filename: str) -> bool:
    import yaml

    loader = _kw(call, "Loader") or (call.args[1] if len(call.args) > 1 else None)
    if loader is None:
        return False
    name = _dotted(loader)
    if name.startswith("yaml."):
        obj = getattr(yaml, name[5:], None)
    else:  # a loader class defined in the same module: resolve it by importing the module
        mod = _module_of(filename)
        obj = getattr(mod, name, None) if mod else None
    return isinstance(obj, type) and issubclass(obj, yaml.SafeLoader)


def _module_of(filename: str) -> Any:
    import importlib

    path = Path(filename)
    if "src" not in path.parts:
        return None
    rel = path.relative_to(REPO / "src").with_suffix("")
    return importlib.import_module(".".join(rel.parts))


def test_scanner_flags_the_unsafe_forms() -> None:
    bad = ("import pickle\nimport joblib\nfrom cloudpickle import loads\n"
           "torch.load(p)\ntorch.load(p, weights_only=False)\nnp.load(p, allow_pickle=True)\n"
           "pd.read_pickle(p)\nyaml.load(t)\nyaml.load(t, Loader=yaml.Loader)\n"
           "yaml.unsafe_load(t)\nmlflow.pyfunc.load_model(u)\n")
    assert len(unsafe_loads(bad)) == 11, unsafe_loads(bad)
    good = ("torch.load(p, weights_only=True, map_location='cpu')\n"
            "np.load(p, allow_pickle=False)\nnp.load(p)\nyaml.load(t, Loader=yaml.SafeLoader)\n"
            "yaml.safe_load(t)\njson.loads(t)\n")
    assert unsafe_loads(good) == []


def test_package_and_stages_never_unpickle() -> None:
    files = _py_files("src", "stages")
    assert len(files) > 20
    loads_seen = {"torch.load": 0, "np.load": 0, "yaml.load": 0}
    problems: list[str] = []
    for path in files:
        text = path.read_text()
        for call in re.findall(r"\b(torch\.load|np\.load|yaml\.load)\(", text):
            loads_seen[call] += 1
        problems += unsafe_loads(text, str(path))
    # the loaders this test guards are really there (a rename would make it vacuous)
    assert all(loads_seen.values()), loads_seen
    assert problems == []


def test_pyfunc_model_is_logged_from_code_not_pickled() -> None:
    tree = ast.parse((REPO / "src/uam_pinn/serving/registry.py").read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and _dotted(n.func) == "mlflow.pyfunc.log_model"]
    assert calls, "log_model call not found"
    for call in calls:
        model = _kw(call, "python_model")
        # models from code: a path (str/Path expression), not an instance built by a call
        assert not isinstance(model, ast.Call) or _dotted(model.func) in ("Path", "str"), \
            ast.unparse(model)


# --------------------------------------------------------------------------- payloads
class _Payload:
    """Unpickling this creates ``marker`` (an open() of it for writing): proof of code run."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):  # noqa: ANN204
        return (open, (self.marker, "w"))


@pytest.fixture()
def marker(tmp_path: Path) -> Iterator[Path]:
    m = tmp_path / "PWNED"
    yield m
    assert not m.exists(), "a loader executed the pickled payload"


def _prove(m: Path, unsafe_load) -> None:
    """The payload really runs under an unsafe loader (so its absence later means something)."""
    assert not m.exists()
    unsafe_load()
    assert m.exists(), "payload did not run under the unsafe loader"
    m.unlink()


# Each writes the payload to a neutral name first (torch.load hands a *.safetensors name to
# safetensors), proves it runs there, then moves it over the model file.
def _raw_pickle(path: Path, m: Path) -> None:
    proof = path.with_name("payload.pkl")
    proof.write_bytes(pickle.dumps({"weights": _Payload(m)}))
    _prove(m, lambda: pickle.loads(proof.read_bytes()))
    proof.replace(path)


def _torch_pickle(path: Path, m: Path) -> None:
    proof = path.with_name("payload.pt")
    torch.save({"model": _Payload(m)}, proof)
    _prove(m, lambda: torch.load(proof, weights_only=False))
    proof.replace(path)


def _npz_with_objects(path: Path, m: Path) -> None:
    proof = path.with_name("payload.npz")
    arrays = {k: np.ones(3) for k in ("means", "covariances", "centre", "half_range",
                                        "out_scale")}
    np.savez(proof, weights=np.array([_Payload(m)], dtype=object), **arrays)
    _prove(m, lambda: np.load(proof, allow_pickle=True)["weights"])
    proof.replace(path)


# --------------------------------------------------------------------------- model dirs
def _ensemble_dir(directory: Path) -> Path:
    from uam_pinn.models import store
    from uam_pinn.models.config import ModelConfig, build_predictor
    from uam_pinn.models.pinn import Normalisation

    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    model = ModelConfig(hidden=(8,))
    directory.mkdir(parents=True)
    store.save_shard(directory, 0, build_predictor([0, 1], model, norm, seed=0))
    store.save_config(directory, model, norm, 2, [[0, 1]], 0, "none", {"kind": "pinn"})
    return directory


def _gmr_dir(directory: Path) -> Path:
    from uam_pinn.models.gmr import GmrPredictor

    GmrPredictor(np.ones(1), np.zeros((1, 24)), np.eye(24)[None], np.zeros(12), np.ones(12),
                 np.ones(12), "delta", 1).save(directory)
    return directory


def _load_ensemble(d: Path) -> Any:
    from uam_pinn.models import store

    return store.load_ensemble(d)


def _load_gmr(d: Path) -> Any:
    from uam_pinn.models.gmr import GmrPredictor

    return GmrPredictor.load(d)


def _load_predictor(d: Path) -> Any:
    from uam_pinn.models.loading import load_predictor

    return load_predictor(d)


STATES = np.zeros((2, 12))


CASES = [
    # (model dir, file replaced, payload writer, loader)
    pytest.param(_ensemble_dir, "shard_000.safetensors", _raw_pickle, _load_ensemble,
                 id="store-shard-pickle"),
    pytest.param(_ensemble_dir, "shard_000.safetensors", _torch_pickle, _load_ensemble,
                 id="store-shard-torch.save"),
    pytest.param(_ensemble_dir, "shard_000.safetensors", _torch_pickle, _load_predictor,
                 id="predictor-shard-torch.save"),
    pytest.param(_ensemble_dir, "config.json", _raw_pickle, _load_predictor,
                 id="predictor-config-pickle"),
    pytest.param(_gmr_dir, "gmr.npz", _raw_pickle, _load_gmr, id="gmr-npz-pickle"),
    pytest.param(_gmr_dir, "gmr.npz", _npz_with_objects, _load_gmr, id="gmr-npz-object-array"),
    pytest.param(_gmr_dir, "gmr.npz", _npz_with_objects, _load_predictor,
                 id="predictor-gmr-object-array"),
    pytest.param(_gmr_dir, "config.json", _raw_pickle, _load_predictor,
                 id="predictor-gmr-config-pickle"),
]


def _refusal(tmp_path: Path, marker: Path, make_dir, victim: str, payload, load) -> str:
    d = make_dir(tmp_path / "model")
    loaded = load(d)  # the untouched folder loads (so the refusal below is the payload's)
    if hasattr(loaded, "predict"):
        assert np.isfinite(loaded.predict(STATES).mean).all()
    payload(d / victim, marker)
    with pytest.raises(ValueError) as info:
        load(d)
    assert not marker.exists()
    return str(info.value)


@pytest.mark.parametrize(("make_dir", "victim", "payload", "load"), CASES)
def test_loader_refuses_a_pickled_payload(tmp_path: Path, marker: Path, make_dir, victim: str,
                                          payload, load) -> None:
    _refusal(tmp_path, marker, make_dir, victim, payload, load)


@pytest.mark.parametrize(("make_dir", "victim", "payload", "load"), CASES)
def test_refusal_is_one_line_naming_the_file(tmp_path: Path, marker: Path, make_dir,
                                             victim: str, payload, load) -> None:
    msg = _refusal(tmp_path, marker, make_dir, victim, payload, load)
    assert "\n" not in msg and victim in msg, msg


def test_training_checkpoint_with_payload_is_refused(tmp_path: Path, marker: Path) -> None:
    from uam_pinn.models.config import ModelConfig
    from uam_pinn.models.pinn import Normalisation
    from uam_pinn.training.loop import TrainConfig, train_shard
    from uam_pinn.training.pairs import PairData

    ckpt = tmp_path / "shard_000.ckpt"
    _torch_pickle(ckpt, marker)
    n = 8
    g = torch.Generator().manual_seed(0)
    pairs = PairData(*(torch.randn(n, k, generator=g, dtype=torch.float32)
                       for k in (12, 12, 12, 6, 6)), segment=torch.zeros(n, dtype=torch.long))
    norm = Normalisation(torch.zeros(12), torch.ones(12), torch.ones(12), torch.ones(12))
    # refused: the damaged checkpoint is a cache miss (a warning), the shard trains afresh
    with pytest.warns(UserWarning, match="unreadable checkpoint"):
        train_shard([0, 1], pairs, norm, _rigid_body(), ModelConfig(hidden=(4,)),
                    TrainConfig(epochs=1), checkpoint=ckpt)
    assert not marker.exists()


def _rigid_body() -> Any:
    from uam_pinn.physics.eom import RigidBody

    return RigidBody.from_principal(181.789, 13051.7, 16660.8, 24735.1)


# =========================================================================== 2. servers
SERVER_CMD = re.compile(r"\bmlflow\s+(?:ui|server|models\s+serve)\b")
LOOPBACK_FLAG = re.compile(r"(?:--host|-h)(?:\s+|=)127\.0\.0\.1(?![\d.])")


def _joined_lines(text: str) -> list[str]:
    """Lines with shell continuations (trailing backslash) joined."""
    out, buf = [], ""
    for line in text.splitlines():
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1] + " "
            continue
        out.append(buf + line)
        buf = ""
    return out + ([buf] if buf else [])


def documented_server_commands(text: str) -> list[str]:
    return [ln.strip() for ln in _joined_lines(text) if SERVER_CMD.search(ln)]


def test_server_command_checker_can_fail() -> None:
    cmds = documented_server_commands(
        "    mlflow ui --backend-store-uri sqlite:///db\n"
        "    mlflow models serve -m m \\\n        -h 0.0.0.0 -p 1\n"
        "    mlflow server --host 127.0.0.1 --port 5000\n")
    assert [bool(LOOPBACK_FLAG.search(c)) for c in cmds] == [False, False, True]


def _user_docs() -> list[tuple[str, str]]:
    docs = [("README.md", (REPO / "README.md").read_text())]
    docs += [(str(p.relative_to(REPO)), p.read_text()) for p in sorted((REPO / "docs").rglob(
        "*.md"))] if (REPO / "docs").is_dir() else []
    for path in _py_files("src", "stages"):  # module docstrings are user docs (--help)
        doc = ast.get_docstring(ast.parse(path.read_text()))
        if doc:
            docs.append((str(path.relative_to(REPO)), doc))
    return docs


def test_documented_server_commands_bind_loopback() -> None:
    found = [(name, cmd) for name, text in _user_docs() for cmd in documented_server_commands(text)]
    names = {name for name, _ in found}
    assert "README.md" in names and len(found) >= 2, found  # mlflow ui and models serve at least
    assert any("mlflow ui" in c for _, c in found) and any("models serve" in c for _, c in found)
    bad = [f"{name}: {cmd}" for name, cmd in found if not LOOPBACK_FLAG.search(cmd)]
    assert bad == [], "documented server commands without --host/-h 127.0.0.1:\n" + "\n".join(bad)


def _words(node: ast.AST) -> list[str]:
    """Elements of a list/tuple literal: a string constant as itself, anything else as code."""
    return [str(e.value) if isinstance(e, ast.Constant) else ast.unparse(e)
            for e in getattr(node, "elts", [])]


def _starts_server(words: list[str]) -> bool:
    for i, w in enumerate(words):
        if "mlflow" not in w.lower():
            continue
        rest = words[i + 1:i + 3]
        if rest[:1] in (["ui"], ["server"]) or rest == ["models", "serve"]:
            return True
    return False


def started_servers(source: str) -> list[list[str]]:
    """argv lists (list/tuple literals) that start an MLflow server: ``<...mlflow> ui``,
    ``<...mlflow> server``, ``<...mlflow> models serve`` (also ``-m mlflow ...``)."""
    return [w for node in ast.walk(ast.parse(source)) if isinstance(node, (ast.List, ast.Tuple))
            for w in [_words(node)] if _starts_server(w)]


def test_started_servers_bind_loopback() -> None:
    found: list[tuple[str, list[str]]] = []
    for path in _py_files("src", "stages", "benchmarks", "tests"):
        text = path.read_text()
        assert "0.0.0.0" not in text or path.name == "test_security.py", f"{path}: 0.0.0.0"
        found += [(str(path.relative_to(REPO)), argv) for argv in started_servers(text)]
    # the benchmarks' scoring server (common.scoring_server, used by bench_serving and
    # bench_forecast), the serving test and the smoke test's tracking server
    assert {"benchmarks/common.py", "tests/e2e/test_serving.py",
            "tests/e2e/test_smoke.py"} <= {f for f, _ in found}, found
    bad = []
    for name, argv in found:
        hosts = [argv[i + 1] for i, w in enumerate(argv[:-1]) if w in ("-h", "--host")]
        hosts += [w.split("=", 1)[1] for w in argv if w.startswith("--host=")]
        if hosts != ["127.0.0.1"]:
            bad.append(f"{name}: {argv}")
    assert bad == [], "\n".join(bad)
    # and the checker sees a server started without a host, and ignores prose
    assert started_servers('cmd = [str(BIN / "mlflow"), "ui", "--port", "5000"]')
    assert started_servers('(sys.executable, "-m", "mlflow", "models", "serve", "-m", u)')
    assert not started_servers('lines = ["ran `mlflow models serve` on loopback", ""]')


def test_ui_links_the_stages_print_are_loopback() -> None:
    from uam_pinn.pipeline import tracking

    assert tracking.run.UI_BASE_URL.startswith("http://127.0.0.1:")


# =========================================================================== 3. reports
ABSOLUTE_PATH = re.compile(
    r"(?:^|[\s\"'`(\[=,:;|*])(/(?:work|home|tmp|root|Users|private/var|var/folders|mnt|media|opt"
    r"|srv|scratch)(?:/[^\s\"'`)\]|,;]*)?)(?=$|[\s\"'`)\]|,;])|\b[A-Za-z]:\\[\w\\]|file:///")
SECRETS = [
    re.compile(r"AKIA[0-9A-Z]{16}"),                                  # AWS access key id
    re.compile(r"(?i)aws_secret_access_key"),
    re.compile(r"gh[pousr]_[A-Za-z0-9]{36,}"),                         # GitHub tokens
    re.compile(r"xox[abprs]-[A-Za-z0-9-]{10,}"),                       # Slack tokens
    re.compile(r"-----BEGIN [A-Z ]*PRIVATE KEY-----"),
    re.compile(r"(?i)\b(?:password|passwd|pwd|secret|token|api[_-]?key)\b\s*[=:]\s*\S+"),
    re.compile(r"(?i)authorization:\s*(?:bearer|basic)\s+\S+"),
    re.compile(r"[a-z][a-z0-9+.-]*://[^/\s:@]+:[^/\s@]+@"),            # user:password@host
]


def _png_text(data: bytes) -> str:
    """The text chunks (tEXt, zTXt, iTXt) of a PNG, where metadata such as paths would sit."""
    out, pos = [], 8
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + length]
        if kind == b"tEXt":
            out.append(body.decode("latin-1"))
        elif kind == b"zTXt":
            key, _, rest = body.partition(b"\0")
            out.append(key.decode("latin-1") + " " + zlib.decompress(rest[1:]).decode("latin-1"))
        elif kind == b"iTXt":
            out.append(body.decode("utf-8", "replace"))
        pos += 12 + length
    return "\n".join(out)


def _readable_text(path: Path) -> str:
    data = path.read_bytes()
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png_text(data)
    return data.decode("utf-8", "replace")


def leaks(text: str) -> list[str]:
    home = str(Path.home())
    found = [m.group(0).strip() for m in ABSOLUTE_PATH.finditer(text)]
    for own in {home, str(REPO), os.getcwd()}:
        if len(own) > 1 and own in text:
            found.append(own)
    found += [m.group(0) for rx in SECRETS for m in rx.finditer(text)]
    return found


def test_leak_scanner_can_fail() -> None:
    for planted in ("models from /work/main/models/pinn", "see C:\\Users\\me\\x.csv",
                    "cwd=/tmp/pytest-of-root/x", f"{Path.home()}/repo", "file:///x",
                    "AKIAABCDEFGHIJKLMNOP", "password = hunter2", "token: abc123",
                    "http://user:pw@host/db", "ghp_" + "a" * 36, "/Users/ann/data"):
        assert leaks(planted), planted
    # relative paths, URLs, dates, ratios and markdown are fine
    assert leaks("data/processed/test.parquet, http://127.0.0.1:5000/#/experiments/1, "
                 "2026-12-14T18:59:10, 1/2, | a | b |, `models/pinn`, 0.5 ft/s, "
                 "reports/figures/fig02.png, tokens per s") == []


def test_committed_reports_hold_no_paths_or_secrets() -> None:
    res = subprocess.run(["git", "ls-files", "reports"], cwd=REPO, capture_output=True,
                         text=True, check=True)
    files = [REPO / f for f in res.stdout.splitlines() if f]
    assert any(f.suffix == ".md" for f in files) and any(f.suffix == ".png" for f in files)
    found = {str(f.relative_to(REPO)): hits for f in files if f.is_file()
             for hits in [leaks(_readable_text(f))] if hits}
    assert found == {}, json.dumps(found, indent=1)[:3000]
