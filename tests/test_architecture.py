"""The house rules of the package's layout, read from its source (ast), not from running it."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ibvs_gym"
#: the top-level private modules that every layer may import (shared internals)
SHARED = {"ibvs_gym._checks", "ibvs_gym._numba", "ibvs_gym._io", "ibvs_gym._ray"}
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


def _import_graph(package_dir=PACKAGE):
    """{module: the package's modules it imports}, at any depth of the file (function-level imports too):
    ``from a.b import c`` counts as an import of ``a.b.c`` when that is a module, else of ``a.b``."""
    mods = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {m: set() for m in mods}
    for m, path in mods.items():
        for module, name in _imports(path):
            if not module.startswith("ibvs_gym"):
                continue
            target = f"{module}.{name}" if name and f"{module}.{name}" in mods else module
            if target in mods and target != m:
                graph[m].add(target)
    return graph


def _cycles(graph):
    """The strongly connected components of more than one module (Tarjan's algorithm, iteratively)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif child not in index:
                index[child] = low[child] = counter[0]
                counter[0] += 1
                stack.append(child)
                on.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on:
                low[v] = min(low[v], index[child])
    return out


def test_no_import_cycle_between_the_packages_modules():
    """No module imports, directly or through others, one that imports it back, function-level imports
    included (baselines <-> tuning was such a circle: the gains' JSON form now lives beside the gains)."""
    assert not _cycles(_import_graph())


def test_the_cycle_check_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


#: The floors, from the bottom: a module may import its own floor's and the floors below, never above.
#: (The package's ``__init__`` is the entry, above them all: its ``load_policy`` reaches ``rl``.)
FLOORS = (
    ("_checks", "_numba", "_io", "_ray"),
    ("geometry",),
    ("camera",),
    ("features",),
    ("controllers",),
    ("sim",),
    ("plants",),
    ("arm",),
    ("envs",),
    ("policies",),
    ("baselines", "evaluation", "stats", "report"),
    ("tuning", "robustness", "contact_evaluation"),
    ("rl",),
    ("benchmark",),
)
#: The package's entries, above every floor: ``__init__`` and the command line (``python -m ibvs_gym``).
ENTRIES = ("__main__",)


def _floor_violations(graph):
    floor = {name: i for i, names in enumerate(FLOORS) for name in names}
    out = []
    for a, targets in graph.items():
        pa = a.split(".")
        if len(pa) < 2 or pa[1] in ENTRIES:
            continue  # the package's entries
        for b in targets:
            if "." not in b:  # the package's __init__, above every floor
                out.append(f"{a} -> {b}")
                continue
            pb = b.split(".")[1]
            if pb != pa[1] and floor[pb] > floor[pa[1]]:
                out.append(f"{a} -> {b}")
    return out


def test_every_package_stands_on_the_floors_below_it():
    """No import runs back up (function-level imports included): the arm's plant once imported the envs'
    actuator and ending reasons, a floor above it; both now live in ``plants``, below the arm and the envs."""
    graph = _import_graph()
    tops = {m.split(".")[1] for m in graph if m.count(".")}
    assert tops - set(ENTRIES) == {name for names in FLOORS for name in names}, "a package without a floor"
    assert not _floor_violations(graph)


def test_the_floor_check_sees_an_upward_import():
    assert _floor_violations({"ibvs_gym.arm.plant": {"ibvs_gym.envs.task"}}) == [
        "ibvs_gym.arm.plant -> ibvs_gym.envs.task"
    ]
    assert not _floor_violations({"ibvs_gym.envs.core": {"ibvs_gym.plants.camera", "ibvs_gym.envs.task"}})
    assert _floor_violations({"ibvs_gym.benchmark.cli": {"ibvs_gym"}}) == ["ibvs_gym.benchmark.cli -> ibvs_gym"]


def test_the_pre_commit_hooks_run_what_make_lint_runs():
    """Each hook's command is one of ``make lint``'s, and every one of those has a hook."""
    import re

    import yaml

    root = PACKAGE.parent
    hooks = yaml.safe_load((root / ".pre-commit-config.yaml").read_text())["repos"][0]["hooks"]
    make = (root / "Makefile").read_text()
    lint = re.search(r"^lint:.*\n((?:\t.*\n)+)", make, re.M).group(1)
    # the Makefile's "." is the whole tree; a hook is given the files to commit instead
    commands = [re.sub(r" \.$", "", line.strip().replace("$(VENV)", ".venv")) for line in lint.splitlines()]
    assert sorted(h["entry"] for h in hooks) == sorted(commands)
    assert all(h["language"] == "system" for h in hooks)  # the lock file's tools, nothing downloaded


def test_no_package_module_is_over_500_lines():
    """A module that grows past this is a package waiting to happen (policies.py was 885 lines, the
    benchmark's library 1,170 in a script)."""
    long = {
        str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py") if (n := len(p.read_text().splitlines())) > 500
    }
    assert not long, long
