"""Every exception class companion/ (resp. sim/) defines derives from CompanionError (resp.
SimError): one hierarchy per package, each keeping the builtin base its callers catch."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from types import ModuleType

import pytest

import companion
import sim
from companion.config import ConfigError
from companion.errors import CompanionError
from companion.fleet.service import PreflightRefusedError
from sim.errors import SimError
from sim.fleet.errors import LaunchError
from sim.fleet.processes import ProcessFailedError


def _exception_classes(package: ModuleType) -> list[type[BaseException]]:
    found: dict[str, type[BaseException]] = {}
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if info.name.endswith(".__main__"):  # running it is what importing it does
            continue
        module = importlib.import_module(info.name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


@pytest.mark.parametrize(("package", "base"), [(companion, CompanionError), (sim, SimError)])
def test_every_exception_derives_from_the_package_base(
        package: ModuleType, base: type[Exception]) -> None:
    classes = _exception_classes(package)
    assert base in classes and len(classes) > 1
    stray = [f"{c.__module__}.{c.__qualname__}" for c in classes if not issubclass(c, base)]
    assert not stray, f"not derived from {base.__name__}: {stray}"


def test_builtin_bases_are_kept() -> None:
    """``except ValueError`` / ``except RuntimeError`` still catch what they caught."""
    assert issubclass(ConfigError, ValueError) and issubclass(LaunchError, ValueError)
    assert issubclass(PreflightRefusedError, RuntimeError)
    assert issubclass(ProcessFailedError, RuntimeError)
