"""The layers of docs/architecture.md, held: every import in groundstation/ and simlink/ (lazy
ones inside functions too) points down the list avoid <- mav <- core <- shell <- tools, the
fake autopilot uses only the pure avoidance, the codec and signing, and the sans-IO layers
import nothing that opens a socket, a file or reads a clock."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ORDER = ["avoid", "mav", "core", "shell", "tools"]
# what opens sockets or files, runs processes or threads, or reads a clock: never below the shell
IO_MODULES = {"socket", "selectors", "time", "os", "subprocess", "threading", "asyncio", "aiohttp",
              "signal", "shutil", "tempfile", "pathlib", "pymavlink.mavutil", "groundstation.shell"}
FAKE_MAY_USE = ("groundstation.avoid", "groundstation.mav.codec", "groundstation.mav.signing")


def modules(pkg: str):
    for path in sorted((REPO / pkg).rglob("*.py")):
        yield path, ".".join(path.relative_to(REPO).with_suffix("").parts)


def imports(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in the file, relative ones resolved."""
    out = []
    package = name.rsplit(".", 1)[0] if not path.name == "__init__.py" else name
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            # "from pkg import mod" names a module when pkg is a package of ours
            for a in node.names:
                full = f"{base}.{a.name}"
                out.append((node.lineno, full if (REPO / full.replace(".", "/")).with_suffix(".py").exists() else base))
    return out


def layer(module: str) -> int | None:
    parts = module.split(".")
    if parts[0] == "groundstation" and len(parts) > 1 and parts[1] in ORDER:
        return ORDER.index(parts[1])
    return None


def upward_imports() -> list[str]:
    bad = []
    for path, name in modules("groundstation"):
        mine = layer(name)
        for line, mod in imports(path, name):
            where = f"{path.relative_to(REPO)}:{line} imports {mod}"
            if mod.split(".")[0] == "simlink":
                bad.append(where + " (groundstation never imports simlink)")
            other = layer(mod)
            if mine is not None and other is not None and other > mine:
                bad.append(where + f" ({ORDER[mine]} may not import {ORDER[other]})")
            if mine is not None and mine <= ORDER.index("core") and any(
                    mod == m or mod.startswith(m + ".") for m in IO_MODULES):
                bad.append(where + f" ({ORDER[mine]} is sans-IO)")
    for path, name in modules("simlink"):
        if not name.startswith("simlink.fake"):
            continue
        for line, mod in imports(path, name):
            if mod.startswith("groundstation") and not mod.startswith(FAKE_MAY_USE):
                bad.append(f"{path.relative_to(REPO)}:{line} imports {mod} (the fake uses only {', '.join(FAKE_MAY_USE)})")
            if mod.startswith("simlink.") and not mod.startswith("simlink.fake"):
                bad.append(f"{path.relative_to(REPO)}:{line} imports {mod} (the fake is below the world)")
    return bad


def test_every_import_points_down_the_layers():
    bad = upward_imports()
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expect", [
    ("from groundstation.shell import journal\n", "core may not import shell"),
    ("import time\n", "core is sans-IO"),
    ("def f():\n    from groundstation.tools import cli\n", "core may not import tools"),
])
def test_the_walk_sees_an_upward_import(tmp_path, monkeypatch, source, expect):
    """The walk itself: an upward import planted in a copy of the core is reported."""
    import shutil
    root = tmp_path / "repo"
    shutil.copytree(REPO / "groundstation", root / "groundstation", ignore=shutil.ignore_patterns("__pycache__"))
    (root / "simlink").mkdir()
    (root / "groundstation" / "core" / "planted.py").write_text(source)
    monkeypatch.setattr(__import__(__name__), "REPO", root)
    bad = upward_imports()
    assert any("planted.py" in b and expect in b for b in bad), bad
