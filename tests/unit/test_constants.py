"""One definition of each physical constant (``uam_pinn.physics.constants``): its value from an
independent route, and no other module of the package, the stages or the benchmarks declares
the same number again (a numeric literal within 1e-6 of one) or a module-level name of it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from uam_pinn.physics import constants

ROOT = Path(__file__).resolve().parents[2]
HOME = ROOT / "src" / "uam_pinn" / "physics" / "constants.py"
#: The constants' values, read from the module (every public float of it).
VALUES = {name: value for name, value in vars(constants).items()
          if not name.startswith("_") and isinstance(value, float)}


def _sources() -> list[Path]:
    return sorted(p for d in ("src", "stages", "benchmarks") for p in (ROOT / d).rglob("*.py")
                  if p != HOME)


def test_knots_to_ft_per_s_from_the_definitions() -> None:
    # 1 kt = 1 international nautical mile (1852 m) per hour; 1 ft = 0.3048 m exactly, so
    # 1 kt = 1852 / (3600 * 0.3048) ft/s = 1.68780985710...
    assert constants.KT_TO_FPS == pytest.approx(1852.0 / (3600.0 * 0.3048), rel=1e-15)
    assert abs(constants.KT_TO_FPS - 1.6878098571) < 1e-10
    assert 100.0 * constants.KT_TO_FPS == pytest.approx(168.78098571, rel=1e-10)


def test_the_module_holds_the_constants_the_package_uses() -> None:
    assert {"G_FTPS2", "RHO_SEA_LEVEL", "KT_TO_FPS"} <= set(VALUES)


def _redeclared(path: Path) -> list[str]:
    """Where ``path`` declares a constant of physics.constants again: a float literal within
    1e-6 (relative) of its value, or a module-level assignment to its name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = [f"line {node.lineno}: literal {node.value!r} is {name}"
             for node in ast.walk(tree)
             if isinstance(node, ast.Constant) and isinstance(node.value, float)
             for name, value in VALUES.items() if abs(node.value - value) <= 1e-6 * abs(value)]
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        found += [f"line {node.lineno}: assigns {t.id}" for t in targets
                  if isinstance(t, ast.Name) and t.id in VALUES]
    return found


@pytest.mark.parametrize("path", _sources(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_module_declares_a_constant_again(path: Path) -> None:
    found = _redeclared(path)
    assert not found, f"{path.relative_to(ROOT)} declares a constant again: {found}"


def test_the_scan_finds_a_redeclared_constant(tmp_path: Path) -> None:
    """The check above can fail: the old rounded knots conversion, a gravity of its own and a
    density under the constant's name are all caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("KT = 1.6878098571\nG = 32.174\nRHO_SEA_LEVEL = 0.002377\n")
    assert _redeclared(bad) == ["line 1: literal 1.6878098571 is KT_TO_FPS",
                                "line 2: literal 32.174 is G_FTPS2",
                                "line 3: assigns RHO_SEA_LEVEL"]
