"""The public API: every name a user needs is a name of ``servocon``, and ``import servocon`` stays light."""

import inspect
import os
import subprocess
import sys
from pathlib import Path

import pytest

import servocon
import servocon.exceptions
from test_structure import import_circles, import_graph

SRC = str(Path(__file__).resolve().parents[1] / "src")


@pytest.mark.parametrize("name", servocon.__all__)
def test_every_public_name_resolves(name):
    assert getattr(servocon, name) is not None


def test_dir_lists_every_public_name():
    assert set(servocon.__all__) <= set(dir(servocon))


def test_every_exception_and_warning_is_public():
    classes = {
        name
        for name, value in vars(servocon.exceptions).items()
        if inspect.isclass(value) and issubclass(value, Exception) and value.__module__ == "servocon.exceptions"
    }
    # The finder sees the module's classes (the two the public API lacked once among them).
    assert {"ServoconError", "UncertainAnalysisError", "ControlSingularityError"} <= classes
    assert classes <= set(servocon.__all__)
    for name in classes:
        assert getattr(servocon, name) is getattr(servocon.exceptions, name)


def test_the_names_of_the_guide_are_public():
    # What the README, docs/ and examples/ used to import from deeper modules.
    guide = {"make_symbols", "plain_symbols", "compare", "NewtonOptions", "Step", "BandLimitedNoise"}
    guide |= {"TrackingResult", "simulate", "verify", "plot_map", "plot_stable_inversion", "POSITIVE"}
    assert guide <= set(servocon.__all__)


def test_unknown_names_raise_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        servocon.nope  # noqa: B018


def test_lazy_names_create_no_import_circle():
    # The lazy names are imported by importlib: their edges from the package join the structure's import graph.
    graph = import_graph()
    graph["servocon"] |= set(servocon._LAZY.values())
    assert import_circles(graph) == []


def test_import_servocon_imports_no_plotting_tables_or_cluster_library():
    code = (
        "import sys, servocon\n"
        "heavy = ('matplotlib', 'pandas', 'dask', 'scipy.signal', 'scipy.integrate', 'yourdfpy')\n"
        "print(','.join(m for m in heavy if m in sys.modules))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": SRC}
    )
    assert done.stdout.strip() == ""
