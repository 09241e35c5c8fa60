"""The house rules of the package's layout, read from its source (ast), not from running it."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ibvs_gym"
#: the top-level private modules that every layer may import (shared internals)
SHARED = {"ibvs_gym._checks", "ibvs_gym._numba", "ibvs_gym._io"}
MATH_LAYERS = ("geometry", "features", "controllers", "camera.py", "_checks.py", "_numba.py")


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        package = ".".join(parts[:-1])
        yield path, name, package


def _imports(path):
    """(module, imported name or None) of every import in a file."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                yield node.module, alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None


def _within(package, owner):
    return package == owner or package.startswith(owner + ".")


def _violations(package, module, name):
    """What ``from module import name`` in ``package`` reaches of another package's private names.

    A private module (``_x``) belongs to the package that holds it, except the SHARED top-level ones;
    a private name belongs to its module's package, and a top-level module's private names to it alone.
    """
    out = []
    parts = module.split(".")
    for i, part in enumerate(parts):
        prefix = ".".join(parts[: i + 1])
        if part.startswith("_") and prefix not in SHARED and not _within(package, ".".join(parts[:i])):
            out.append(prefix)
    if name is not None and name.startswith("_"):
        is_package = (PACKAGE.parent / module.replace(".", "/")).is_dir()
        owner = module if is_package or module.count(".") == 1 else module.rsplit(".", 1)[0]
        if not _within(package, owner):
            out.append(f"{module}.{name}")
    return out


@pytest.mark.parametrize(("path", "name", "package"), list(_modules()), ids=lambda x: str(x))
def test_no_module_imports_another_packages_private_name(path, name, package):
    for module, imported in _imports(path):
        if module.startswith("ibvs_gym"):
            assert not _violations(package, module, imported), f"{name} imports {module}:{imported}"


def test_the_math_layers_never_import_gymnasium_torch_or_mujoco():
    for layer in MATH_LAYERS:
        paths = [PACKAGE / layer] if layer.endswith(".py") else sorted((PACKAGE / layer).rglob("*.py"))
        for path in paths:
            for module, _ in _imports(path):
                top = module.split(".")[0]
                assert top not in ("gymnasium", "torch", "mujoco", "stable_baselines3"), f"{path.name}: {module}"
                assert not module.startswith(("ibvs_gym.envs", "ibvs_gym.rl", "ibvs_gym.policies")), path.name


def test_the_rule_itself_sees_the_old_violations():
    """The imports the seams issue found are flagged (the check can fail)."""
    assert _violations("ibvs_gym.sim", "ibvs_gym.controllers._common", "check_limit")
    assert _violations("ibvs_gym.envs", "ibvs_gym._kernels", "_se3_exp_into")
    assert _violations("ibvs_gym.envs", "ibvs_gym.geometry._batch", "as_batch")
    assert _violations("ibvs_gym.envs", "ibvs_gym.controllers.law", "_check")
    assert not _violations("ibvs_gym.controllers", "ibvs_gym.controllers.law", "_check")
    assert not _violations("ibvs_gym.envs", "ibvs_gym._checks", "as_batch")
    assert not _violations("ibvs_gym.envs", "ibvs_gym.controllers", "IBVS")
