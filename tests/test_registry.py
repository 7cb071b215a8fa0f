"""The controller registry reads the designs' table (:data:`classical.designs.DESIGNS`):
exactly its names, its descriptions, an error naming the known names, and no state that a
reload could break."""

from __future__ import annotations

import subprocess
import sys
from types import MappingProxyType

import pytest

from classical import designs, registry
from classical.registry import get_controller, list_controllers


def test_lists_exactly_the_tables_names_and_descriptions() -> None:
    listed = list_controllers()
    assert list(listed) == sorted(designs.DESIGNS)
    assert listed == {name: row.description for name, row in designs.DESIGNS.items()}
    assert designs.DESIGN_NAMES == tuple(designs.DESIGNS)


@pytest.mark.parametrize("name", designs.DESIGN_NAMES)
def test_built_controller_matches_its_row(name: str) -> None:
    c = get_controller(name)
    assert c.name == name
    assert c.describe() == designs.DESIGNS[name].description


def test_registry_follows_the_table(monkeypatch) -> None:
    """A table with one more row is listed and built without any registration call."""
    row = designs.Design(designs.DESIGNS["case1"].factory, "a test row")
    monkeypatch.setattr(designs, "DESIGNS", MappingProxyType({**designs.DESIGNS, "extra": row}))
    assert list_controllers()["extra"] == "a test row"
    assert get_controller("extra").name == "case1"
    assert set(list_controllers()) == {*designs.DESIGN_NAMES, "extra"}


def test_unknown_name_lists_the_known_names() -> None:
    with pytest.raises(ValueError, match="unknown controller 'nope'") as err:
        get_controller("nope")
    assert str(err.value).endswith("known: " + ", ".join(sorted(designs.DESIGNS)))


def test_table_is_read_only_and_nothing_registers() -> None:
    with pytest.raises(TypeError):
        designs.DESIGNS["extra"] = designs.DESIGNS["case1"]  # type: ignore[index]
    assert not hasattr(registry, "register")
    assert not hasattr(registry, "_FACTORIES")


def test_reload_of_either_module_is_harmless() -> None:
    """``importlib.reload`` of designs, the registry, and designs again (in a fresh process:
    a reload in this one would drop the designs' tuned-gain caches for later tests)."""
    code = (
        "import importlib\n"
        "import classical.designs as d, classical.registry as r\n"
        "before = r.list_controllers()\n"
        "importlib.reload(d); importlib.reload(r); importlib.reload(d)\n"
        "assert r.list_controllers() == before, r.list_controllers()\n"
        "assert list(before) == sorted(d.DESIGNS)\n"
        "assert r.get_controller('case2').lti(40.0).ninputs == 1\n"
        "print(len(before))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(len(designs.DESIGNS))
