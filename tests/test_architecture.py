"""The house rules of the code base, read off the source: layering, no private names across modules.

Each top-level part of ``idbf_lr`` may import only the parts listed for it below (ground floor first);
nothing imports a ``_private`` name from another module; the scripts use public names only and never
the CLI or the benchmarks; the test folders mirror the package. A new arrow is a design decision: add it
here, on purpose.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

ALLOWED: dict[str, set[str]] = {
    "idbf_lr.certificate": set(),
    "idbf_lr.envs": set(),
    "idbf_lr.splits": set(),
    "idbf_lr.recipes": {"idbf_lr.envs"},
    "idbf_lr.data": {"idbf_lr.envs"},
    # filters -> policies: only to load saved parts (SafetyFilteredPolicy.from_pretrained, the processor step).
    "idbf_lr.filters": {"idbf_lr.certificate", "idbf_lr.policies"},
    "idbf_lr.policies": {"idbf_lr.certificate"},
    "idbf_lr.viz": {"idbf_lr.envs", "idbf_lr.filters"},  # views read the filter's statuses
    "idbf_lr.robots": {"idbf_lr.envs"},  # the simulators as LeRobot robots
    "idbf_lr.train": {
        "idbf_lr.data",
        "idbf_lr.policies",
        "idbf_lr.recipes",
        "idbf_lr.splits",
    },  # data: frame store
    "idbf_lr.eval": {
        "idbf_lr.certificate",
        "idbf_lr.envs",
        "idbf_lr.filters",
        "idbf_lr.policies",
        "idbf_lr.splits",
    },
    "idbf_lr.wrap": {"idbf_lr.envs", "idbf_lr.filters", "idbf_lr.policies"},
    "idbf_lr.publish": {"idbf_lr.filters", "idbf_lr.policies"},
    "idbf_lr.serve": {"idbf_lr.filters"},  # LeRobot's policy server, the filtered type allowed
    "idbf_lr.demo": {"idbf_lr.envs", "idbf_lr.eval", "idbf_lr.policies", "idbf_lr.viz"},
    # bench -> eval: the filter bench times the trust report's imagined closed loop as the report runs it.
    "idbf_lr.bench": {
        "idbf_lr.certificate",
        "idbf_lr.data",
        "idbf_lr.envs",
        "idbf_lr.eval",
        "idbf_lr.filters",
        "idbf_lr.policies",
        "idbf_lr.recipes",
    },
}
TOP = {"idbf_lr.cli"}  # the command line may import anything
# torch.Tensor._version: the in-place version counter; LeRobot 0.4.4's Diffusion / VQ-BeT ``_queues``: the
# observation history their predict_action_chunk reads and only their select_action fills (no public setter).
THIRD_PARTY_PRIVATE = {"_version", "_queues"}


def modules(folder: str) -> list[tuple[str, Path, ast.Module]]:
    out = []
    for path in sorted((REPO / folder).rglob("*.py")):
        name = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        out.append((name, path, ast.parse(path.read_text(), filename=str(path))))
    return out


def project_imports(tree: ast.Module) -> list[tuple[str, list[str], int]]:
    """(module, imported names, line) of every ``idbf_lr`` import in ``tree``."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "idbf_lr":
            found.append((node.module, [a.name for a in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names if a.name.split(".")[0] == "idbf_lr"]
    return found


def part(module: str) -> str:
    return ".".join(module.split(".")[:2])


PACKAGE = modules("idbf_lr")


def test_every_part_of_the_package_has_a_place_in_the_layering():
    parts = {part(name) for name, _, _ in PACKAGE} - {"idbf_lr"}
    assert parts <= set(ALLOWED) | TOP, sorted(parts - set(ALLOWED) - TOP)


@pytest.mark.parametrize("name,path,tree", PACKAGE, ids=[name for name, _, _ in PACKAGE])
def test_imports_follow_the_layering(name, path, tree):
    if part(name) in TOP or name == "idbf_lr":
        return
    allowed = ALLOWED[part(name)] | {part(name)}
    wrong = [f"{m} (line {line})" for m, _, line in project_imports(tree) if part(m) not in allowed]
    assert not wrong, f"{path.relative_to(REPO)} imports {wrong}"


@pytest.mark.parametrize("folder", ["idbf_lr", "scripts", "tests"])
def test_no_private_name_is_imported_or_reached_across_modules(folder):
    problems = []
    for _, path, tree in modules(folder):
        for module, names, line in project_imports(tree):
            problems += [
                f"{path.relative_to(REPO)}:{line} imports {n}"
                for n in names
                if n.startswith("_") and not (n.startswith("__") and n.endswith("__"))
            ]
            if any(p.startswith("_") and not p.startswith("__") for p in module.split(".")):
                problems.append(f"{path.relative_to(REPO)}:{line} imports {module}")
        if folder == "tests":
            continue  # tests may look at an object's own private state
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")) or node.attr.startswith(
                "__"
            ):
                continue
            owner = node.value
            if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                continue
            if isinstance(owner, ast.Call) and getattr(owner.func, "id", None) == "super":
                continue
            if node.attr not in THIRD_PARTY_PRIVATE:
                problems.append(f"{path.relative_to(REPO)}:{node.lineno} reaches {ast.unparse(node)}")
    assert not problems, problems


def test_scripts_use_the_library_not_the_cli_or_the_benchmarks():
    wrong = [
        f"{path.relative_to(REPO)}:{line} imports {module}"
        for _, path, tree in modules("scripts")
        for module, _, line in project_imports(tree)
        if part(module) in ("idbf_lr.cli", "idbf_lr.bench")
    ]
    assert not wrong, wrong


def test_the_test_folders_mirror_the_package():
    """Each folder of tests/ is named after a part of ``idbf_lr`` (tests/golden: recorded outputs)."""
    parts = {part(name).split(".")[1] for name, _, _ in PACKAGE if name != "idbf_lr"}
    folders = {
        path.name
        for path in (REPO / "tests").iterdir()
        if path.is_dir() and not path.name.startswith((".", "__")) and path.name != "golden"
    }
    assert folders <= parts, sorted(folders - parts)


def test_the_public_api_resolves():
    import idbf_lr

    missing = [name for name in idbf_lr.__all__ if name != "__version__" and not hasattr(idbf_lr, name)]
    assert not missing, missing
