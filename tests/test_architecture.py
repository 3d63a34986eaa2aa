"""The rooms' arrows point one way (DESIGN.md): a test, so a stray import fails CI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("firmware_protocol", "drivers", "robot", "recon", "hil_mocks", "typed_yaml")
# typed_yaml (the YAML -> frozen dataclass loader) is a leaf every room but recon may use;
# recon's configs carry its constraints as plain field metadata (docs/architecture-config.md)
ALLOWED = {
    "typed_yaml": set(),
    "firmware_protocol": {"typed_yaml"},
    "drivers": {"firmware_protocol", "typed_yaml", "recon"},  # recon is a leaf: its plain data and geometry
    "recon": set(),
    "hil_mocks": {"firmware_protocol", "typed_yaml"},
    "robot": {"drivers", "firmware_protocol", "recon", "hil_mocks", "typed_yaml"},
}
# robot may use the twins only to start them (`sim`, `demo`); the command line also names
# their exception family so a simulator error prints as one line like any other
HIL_USERS_IN_ROBOT = {"commands_sim.py", "commands_demo.py", "demo_twins.py", "cli.py", "survey_sim.py"}


def _imported_rooms(path: Path, room: str, package: tuple[str, ...] | None = None) -> set[tuple[str, int]]:
    """Rooms of ours that ``path`` imports (absolute ``tunnelbot.X`` or relative ``..X`` reaching above its
    room), with the line. ``package``: the file's package below ``tunnelbot`` (``("drivers", "recording")``
    for drivers/recording/reader.py); by default its room alone."""
    pkg = package if package is not None else (room,)
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[tuple[str, int]] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                parts = node.module.split(".")
                if parts[0] == "tunnelbot" and len(parts) > 1:
                    found.add((parts[1], node.lineno))
            elif node.level - 1 >= len(pkg):  # up past the room: ``from ..X`` in a room, ``...X`` in a sub-package
                if node.module:
                    found.add((node.module.split(".")[0], node.lineno))
                else:
                    for alias in node.names:
                        found.add((alias.name, node.lineno))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "tunnelbot" and len(parts) > 1:
                    found.add((parts[1], node.lineno))
    return {(r, n) for r, n in found if r in ROOMS and r != room}


@pytest.mark.parametrize("room", ROOMS)
def test_rooms_import_only_what_design_allows(room: str):
    bad = []
    for path in sorted((ROOT / room).rglob("*.py")):  # sub-packages too (drivers/recording/, ...)
        package = path.parent.relative_to(ROOT).parts
        for other, line in _imported_rooms(path, room, package):
            allowed = ALLOWED[room]
            if room == "robot" and other == "hil_mocks" and path.name not in HIL_USERS_IN_ROBOT:
                allowed = allowed - {"hil_mocks"}
            if other not in allowed:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {other}")
    assert not bad, "imports against DESIGN.md's arrows:\n" + "\n".join(bad)


def test_the_checker_sees_relative_and_absolute_imports(tmp_path: Path):
    f = tmp_path / "m.py"
    f.write_text("from ..drivers import camera\nfrom tunnelbot.robot.config import Config\nfrom . import x\n")
    assert {r for r, _ in _imported_rooms(f, "recon")} == {"drivers", "robot"}
    # in a sub-package, two dots stay in the room and three leave it
    g = tmp_path / "n.py"
    g.write_text("from ..topics import x\nfrom ...recon import pipeline\nfrom ... import robot\n")
    assert {r for r, _ in _imported_rooms(g, "drivers", ("drivers", "recording"))} == {"recon", "robot"}
