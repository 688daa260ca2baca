"""Every command's --help shows examples that parse, and the module table of docs/architecture.md matches the tree."""

import argparse
import re
import shlex
from pathlib import Path

import pytest

from groundstation.tools import cli as gs_cli
from simlink import cli as sl_cli
from simlink import fleet_cli

REPO = Path(__file__).resolve().parents[1]
TOPS = {"groundstation": gs_cli.build_parser, "simlink": sl_cli.build_parser}


def walk(parser, name):
    """(name, parser) for the parser and every subparser below it."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from walk(sub, f"{name} {sub_name}")


PARSERS = [*walk(gs_cli.build_parser(), "groundstation"), *walk(sl_cli.build_parser(), "simlink"),
           ("simlink fleet (python -m simlink.fleet_cli)", fleet_cli.build_parser())]


def examples(help_text: str) -> list[str]:
    """The command lines of the help's "examples:" section."""
    section = help_text.split("examples:", 1)[1]
    return [line.strip() for line in section.splitlines() if line.startswith("  ") and not line.startswith("    ")
            and line.split()[0] in TOPS]


@pytest.mark.parametrize("name, parser", PARSERS, ids=[n for n, _ in PARSERS])
def test_every_help_has_examples_that_parse(name, parser):
    text = parser.format_help()
    assert re.search(r"^examples?:$", text, re.M), f"{name} --help has no examples section"
    lines = examples(text)
    assert lines, f"{name} --help: no command line under examples"
    verb = name.split(" (")[0].split()
    assert any(line.split()[:len(verb)] == verb for line in lines), f"{name}: no example of this command itself"
    for line in lines:
        words = shlex.split(line)
        TOPS[words[0]]().parse_args(words[1:])         # exits (fails the test) on a bad example


def readme_paths() -> list[str]:
    text = (REPO / "docs" / "architecture.md").read_text()
    table = text.split("## Modules", 1)[1].split("\n## ", 1)[0]
    paths = []
    for row in table.splitlines():
        if not row.startswith("| `"):
            continue
        folder = ""
        for name in re.findall(r"`([^`]+)`", row.split("|")[1]):
            if "/" in name.rstrip("/"):
                folder = name.rsplit("/", 1)[0] + "/"
                paths.append(name)
            elif name.endswith("/"):
                paths.append(name)
            else:
                paths.append(folder + name)       # `simlink/world/fleet.py`, `impair.py`: the same folder
    return paths


def test_readme_table_names_every_module_and_only_real_paths():
    named = readme_paths()
    missing = [p for p in named if not (REPO / p).exists()]
    assert not missing, f"docs/architecture.md names paths that do not exist: {missing}"
    modules = sorted(str(p.relative_to(REPO)) for d in ("groundstation", "simlink") for p in (REPO / d).rglob("*.py")
                     if p.name != "__init__.py")
    unnamed = [m for m in modules if m not in named]
    assert not unnamed, f"docs/architecture.md's table does not name: {unnamed}"
