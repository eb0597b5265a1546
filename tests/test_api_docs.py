r"""The docstrings as an API reference: pdoc builds it from the (Google style) docstrings
without a warning (the documentation site's reference, docs/api/*.md, renders the same
docstrings with mkdocstrings; tests/test_docs_site.py builds it). Standalone pages, from every
public module of the package:

MUJOCO_GL=disable .venv/bin/python -m pdoc -d google -o /tmp/api mobman/*.py mobman/*/*.py '!.*\._'

Here the reference is built once into a temporary directory with pdoc's Python API; any warning
pdoc emits (an annotation it cannot resolve, a module it cannot import, ...) fails the test, and
so does a cross-reference (``:class:``, ``:func:``, ``:meth:``, ...) that links nowhere.
"""

from __future__ import annotations

import html
import importlib
import inspect
import pkgutil
import re
import warnings
from pathlib import Path

import pytest

# pdoc's standalone pages: the documentation site (tests/test_docs_site.py, mkdocstrings) is the
# reference users read; these checks of the same docstrings run with ``pytest -m slow``
pytestmark = pytest.mark.slow

pdoc = pytest.importorskip("pdoc", minversion="14", reason="pdoc is in the test and docs extras")

import mobman  # noqa: E402

#: a cross-reference role in a docstring, as pdoc's reStructuredText pass reads it
ROLE = re.compile(r"(?::py)?:(mod|func|data|const|class|meth|attr|exc|obj):`([^`]+)`")

#: (page module, qualname on that page, where the object is defined): the objects a user meets
#: first, on the page of their module (and those re-exported by ``mobman`` on its page)
KEY_OBJECTS = [
    ("mobman", "TeamController.step", "mobman.control.team"),
    ("mobman", "load_robot", "mobman.robots.catalog"),
    ("mobman", "MobileManipulator", "mobman.robots.model"),
    ("mobman.control.team", "TeamController", "mobman.control.team"),
    ("mobman.control.team", "TeamController.step", "mobman.control.team"),
    ("mobman.robots.catalog", "load_robot", "mobman.robots.catalog"),
    ("mobman.robots.model", "MobileManipulator", "mobman.robots.model"),
    ("mobman.experiments.scenario", "Scenario", "mobman.experiments.scenario"),
    ("mobman.experiments.runner", "run_scenario", "mobman.experiments.runner"),
    ("mobman.world.plant", "Plant", "mobman.world.plant"),
    ("mobman.world.pinocchio_plant", "PinocchioPlant", "mobman.world.pinocchio_plant"),
    ("mobman.world.mujoco_plant", "MujocoPlant", "mobman.world.mujoco_plant"),
    ("mobman.world.simulation", "Simulation", "mobman.world.simulation"),
    # the layers of Fig. 1
    ("mobman.control.planning", "FormationPlan", "mobman.control.planning"),
    ("mobman.control.formation", "FormationController", "mobman.control.formation.controller"),
    ("mobman.control.kinematic.pinv", "PseudoInverseController", "mobman.control.kinematic.pinv"),
    ("mobman.control.kinematic.qp", "QPController", "mobman.control.kinematic.qp"),
    ("mobman.control.kinematic.secondary", "SecondaryObjectives",
     "mobman.control.kinematic.secondary"),
    ("mobman.control.compensation", "DynamicCompensation", "mobman.control.compensation"),
    ("mobman.control.avoidance", "PlatformAvoidance", "mobman.control.avoidance.platform"),
    ("mobman.world.sensing", "LaserRangefinder", "mobman.world.sensing"),
    ("mobman.world.environment", "Environment", "mobman.world.environment"),
]


def public_modules() -> list[str]:
    """``mobman`` and every submodule without a ``_``-prefixed part (what the glob selects)."""
    found = pkgutil.walk_packages(mobman.__path__, "mobman.")
    return ["mobman"] + sorted(
        m.name for m in found if not any(part.startswith("_") for part in m.name.split("."))
    )


def page(root: Path, module: str) -> Path:
    """The HTML page pdoc writes for a module."""
    *parents, leaf = module.split(".")
    return root.joinpath(*parents, f"{leaf}.html")


def text(markup: str) -> str:
    """Rendered HTML as plain text, whitespace collapsed."""
    return " ".join(html.unescape(re.sub(r"<[^>]+>", "", markup)).split())


def plain(docstring_line: str) -> str:
    """A docstring line as pdoc renders it, as plain text: roles and backticks resolved."""

    def role(m: re.Match[str]) -> str:
        return m.group(2) + ("()" if m.group(1) in ("func", "meth") else "")

    return " ".join(ROLE.sub(role, docstring_line).replace("`", "").split())


@pytest.fixture(scope="module")
def api_docs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str], list[str]]:
    modules = public_modules()
    # Imported first, outside pdoc's import sandbox: it replaces subprocess.Popen, which breaks
    # the probe of glfw that `import mujoco` runs (the command above sets MUJOCO_GL=disable
    # for that); and what third-party libraries warn at import is no docstring problem.
    for name in modules:
        importlib.import_module(name)
    out = tmp_path_factory.mktemp("api")
    pdoc.render.configure(docformat="google")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*modules, output_directory=out)
    return out, modules, [f"{w.category.__name__}: {w.message}" for w in caught]


def test_pdoc_builds_the_reference_without_a_warning(api_docs):
    out, modules, caught = api_docs
    assert not caught, "pdoc warned:\n" + "\n".join(caught)
    assert (out / "index.html").is_file()
    missing = [name for name in modules if not page(out, name).is_file()]
    assert not missing, f"no page for {missing}"


@pytest.mark.parametrize(("module", "qualname", "defined_in"), KEY_OBJECTS,
                         ids=[f"{m}:{q}" for m, q, _ in KEY_OBJECTS])
def test_key_objects_have_a_page_with_their_docstring(api_docs, module, qualname, defined_in):
    out, _, _ = api_docs
    obj = importlib.import_module(defined_in)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    first_line = plain(inspect.getdoc(obj).splitlines()[0])
    markup = page(out, module).read_text(encoding="utf-8")
    anchor = markup.find(f'id="{qualname}"')
    assert anchor >= 0, f"{qualname} is not on the page of {module}"
    start = markup.find('<div class="docstring">', anchor)
    assert start >= 0, f"{qualname} has no docstring on the page of {module}"
    docstring = text(markup[start:markup.find("</div>", start)])
    assert docstring.startswith(first_line), (qualname, first_line, docstring[:200])


def test_cross_references_resolve(api_docs):
    """Every role links somewhere; a name pdoc does not document belongs in ``double backticks``."""
    out, modules, _ = api_docs
    problems = []
    for name in modules:
        module = importlib.import_module(name)
        source = inspect.getsource(module)
        markup = page(out, name).read_text(encoding="utf-8")
        for m in ROLE.finditer(source):
            shown = m.group(2) + ("()" if m.group(1) in ("func", "meth") else "")
            line = source.count("\n", 0, m.start()) + 1
            if f"<code>{html.escape(shown)}</code>" in markup:
                problems.append(f"{name}:{line}: {m.group(0)} links nowhere")
            if m.group(2).startswith("~"):
                problems.append(f"{name}:{line}: {m.group(0)}: pdoc shows the '~'")
        if "::</p>" in markup:
            problems.append(f"{name}: a reStructuredText '::' shows in the page (use ':')")
    assert not problems, "\n".join(problems)


def test_every_namedtuple_field_has_its_own_docstring():
    """Fields read their entry of the class's Attributes section, not "Alias for field N"."""
    bare = []
    for name in public_modules():
        module = importlib.import_module(name)
        for cname, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, tuple) and hasattr(obj, "_fields")
                    and obj.__module__ == name and not cname.startswith("_")):
                bare += [f"{name}.{cname}.{f}" for f in obj._fields
                         if (getattr(obj, f).__doc__ or "").startswith("Alias for field")]
    assert not bare, bare
