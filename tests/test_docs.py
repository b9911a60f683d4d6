"""The documentation: every module has an API page, every public name a docstring, and the site builds with
no warning (broken links and cross-references included)."""

import importlib
import inspect
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
import torchdyn_arm.envs

import torchdyn_arm

DOCS = Path(__file__).resolve().parents[1] / "docs"


def public_modules():
    names = [f"torchdyn_arm.{m.name}" for m in pkgutil.iter_modules(torchdyn_arm.__path__)
             if not m.name.startswith("_") and m.name != "demo"]
    names += ["torchdyn_arm.envs"]
    names += [f"torchdyn_arm.envs.{m.name}" for m in pkgutil.iter_modules(torchdyn_arm.envs.__path__)]
    return names


def test_every_module_has_an_api_page():
    for name in public_modules():
        page = DOCS / "api" / f"{name.removeprefix('torchdyn_arm.')}.md"
        assert page.exists(), f"no API page for {name}: {page}"
        assert f".. automodule:: {name}\n" in page.read_text(), page
        assert page.stem in (DOCS / "api" / "index.md").read_text(), f"{page.stem} is not in the API index"


@pytest.mark.parametrize("name", public_modules())
def test_every_public_name_has_a_docstring(name):
    mod = importlib.import_module(name)
    missing = [] if (mod.__doc__ or "").strip() else [name]
    for attr in mod.__all__:
        obj = getattr(mod, attr)
        if inspect.ismodule(obj) or getattr(obj, "__module__", name) != name:
            continue  # documented where it is defined
        if (inspect.isclass(obj) or inspect.isfunction(obj)) and not (obj.__doc__ or "").strip():
            missing.append(attr)
        if inspect.isclass(obj):
            for key, value in vars(obj).items():
                fn = value.fget if isinstance(value, property) else getattr(value, "__func__", value)
                # an override of a documented base method (gym.Env.step, autograd.Function.forward) keeps its doc
                if not key.startswith("_") and inspect.isfunction(fn) and not inspect.getdoc(getattr(obj, key)):
                    missing.append(f"{attr}.{key}")
    assert not missing, f"public names of {name} without a docstring: {missing}"


def test_docs_build_strictly(tmp_path):
    result = subprocess.run([sys.executable, "-m", "sphinx", "-W", "-n", "--keep-going", "-q", "-b", "html",
                             str(DOCS), str(tmp_path / "html")], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    assert (tmp_path / "html" / "api" / "chain.html").exists()


@pytest.mark.parametrize("name", public_modules())
def test_docstring_examples_run(name):
    import doctest

    import torch

    mod = importlib.import_module(name)
    result = doctest.testmod(mod, extraglobs={"torch": torch, "tda": torchdyn_arm}, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of {name} failed"
