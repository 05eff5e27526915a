"""The package layout holds: one direction of imports between the stages, no import cycle, no machine paths."""
import ast
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "vlaos_core"
# The stages in data-flow order: a stage may import itself and the stages before it.
STAGES = ("spec", "sim", "data", "model", "train", "evaluate", "experiment", "report")
ANY_STAGE = ("bench", "__main__")                    # may import every stage; no stage imports them
UTILITIES = ("atomic", "config", "paths", "diff", "__init__")   # importable by every stage, import no stage


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every vlaos_core module `path` imports, at the top or inside a function (`from a import b` counts a.b
    when b is a module)."""
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            submodules = {f"{base}.{alias.name}" for alias in node.names} & _modules()
            found.update(submodules)
            if len(submodules) < len(node.names):   # some names are the package's own: its __init__ runs
                found.add(base)
    return found & _modules()


def _modules() -> set[str]:
    return {module_name(p) for p in PACKAGE.rglob("*.py")}


def graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) - {module_name(p)} for p in sorted(PACKAGE.rglob("*.py"))}


def stage_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_inside_the_package():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_every_module_belongs_to_a_known_stage():
    unknown = {stage_of(m) for m in graph()} - set(STAGES) - set(ANY_STAGE) - set(UTILITIES)
    assert not unknown, f"modules outside the layout: {sorted(unknown)}; add them to a stage (vlaos_core/__init__.py)"


def test_stages_import_only_earlier_stages():
    wrong = []
    for module, imported in graph().items():
        stage = stage_of(module)
        for target in imported:
            other = stage_of(target)
            if other in UTILITIES or stage in ANY_STAGE:
                continue
            if stage in UTILITIES:
                wrong.append(f"{module} (a utility) imports {target}")
            elif other in ANY_STAGE or STAGES.index(other) > STAGES.index(stage):
                wrong.append(f"{module} ({stage}) imports {target} ({other})")
    assert not wrong, "imports against the data flow:\n" + "\n".join(sorted(wrong))


def test_the_models_know_neither_the_environment_nor_the_dataset():
    """The model reads widths from its config (filled from the data); the environment's action format and the
    observation batches live in evaluate/policy.py, the adapter between them."""
    forbidden = ("vlaos_core.sim", "vlaos_core.data.dataset", "vlaos_core.evaluate")
    wrong = [f"{module} imports {target}" for module, imported in graph().items()
             if module.startswith("vlaos_core.model") for target in imported
             if any(target == f or target.startswith(f + ".") for f in forbidden)]
    assert not wrong, "\n".join(sorted(wrong))


def test_every_package_says_what_it_owns_and_may_import():
    for init in sorted(PACKAGE.glob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        assert "import" in doc.lower(), f"{init.relative_to(REPO)}: the docstring should say what it may import"


# An absolute path under a machine's usual roots (not an HDF5 path like /data/demo_0).
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:home|Users|root|work|mnt|tmp|private|opt|srv|scratch)/[\w.-]+")


def test_no_tracked_file_holds_a_machine_path():
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    found = []
    for name in tracked:
        path = REPO / name
        if not path.is_file() or path.stat().st_size > 5_000_000:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:      # images, checkpoints
            continue
        if str(REPO) in text:
            found.append(f"{name}: the repository's own absolute path")
        found += [f"{name}: {m.group(0)}" for m in MACHINE_PATH.finditer(text)]
    assert not found, "absolute paths of a machine in tracked files:\n" + "\n".join(found[:20])


def test_the_path_check_catches_a_machine_path():
    assert MACHINE_PATH.search('cwd = "' + "/home" + '/alice/vlaos-kit/runs"')   # split: this file is tracked too
    assert not MACHINE_PATH.search("data/demo_0/obs and group /data/demo_1/actions")


README = REPO / "README.md"
LINK = re.compile(r"\]\(([^)\s]+)\)")


def markdown_texts() -> dict[Path, str]:
    """The README, docs/, the figures' READMEs and the notebooks' markdown cells, by file."""
    import json
    texts = {path: path.read_text(encoding="utf-8")
             for path in [README, *REPO.glob("docs/*.md"), *REPO.glob("figures/**/README.md")]}
    for notebook in REPO.glob("notebooks/*.ipynb"):
        cells = json.loads(notebook.read_text(encoding="utf-8"))["cells"]
        texts[notebook] = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    return texts


def test_every_relative_link_resolves_to_a_file_in_the_repository():
    broken = []
    for path, text in markdown_texts().items():
        for target in LINK.findall(text):
            if target.startswith(("http://", "https://", "#", "mailto:")):
                continue
            if not (path.parent / target.split("#")[0]).exists():
                broken.append(f"{path.relative_to(REPO)}: {target}")
    assert not broken, "links to nothing:\n" + "\n".join(broken)


def test_the_readme_is_a_front_door():
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines; the front door is read in five minutes (<= 250)"
    first = "\n".join(lines[:60])
    assert "python -m vlaos_core reproduce --profile quick" in first and "python -m pytest -q tests" in first
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "a date in the README: its history belongs in docs/"
    hashes = set(re.findall(r"\b[0-9a-f]{7,40}\b", text))
    commits = [h for h in hashes if subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{h}^{{commit}}"],
                                                   cwd=REPO, capture_output=True).returncode == 0]
    assert not commits, f"commit hashes in the README (provenance is the manifests'): {commits}"


NAME_DISPATCH = re.compile(r'== *"(L|V|IF)"|in \("L"|paradigm *== *"(A|I-I|I-E|H)"')


def test_no_planning_representation_or_paradigm_is_dispatched_by_its_name():
    """What a representation or a paradigm is lives in spec's registries (REPRESENTATIONS, PARADIGM_PARTS):
    the other modules read its declared facts, so a new one is one entry, not a dozen edits."""
    found = [f"{path.relative_to(REPO)}:{n}: {line.strip()}" for path in sorted(PACKAGE.rglob("*.py"))
             if path.name != "spec.py"
             for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1) if NAME_DISPATCH.search(line)]
    assert not found, "dispatch by name outside spec.py:\n" + "\n".join(found)
