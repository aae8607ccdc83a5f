"""The import rules of docs/design.md §1, checked on the source with ``ast`` (nothing is imported).

Layers, lowest first: assets < sim < render < tasks < batch < agents < experiments < benchmarks
< cli. A module may import its own layer and the layers below it; uavmj.sim only uavmj.sim and
uavmj.assets; benchmarks anything but the CLI. Module-level imports form no cycle. An import
inside a function is only for a slow package (torch, ray, matplotlib, scipy, trimesh), directly
or through a uavmj module that imports one at its top, or for a GL backend, with a comment on
its line or the line above saying why; tqdm is cheap (about 0.08 s against about 1.2 s for
torch) and is imported at the top. Starting the command line loads none of the slow packages. Every
``docs/design.md §N`` reference in the code names a section of docs/design.md.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from dataclasses import dataclass
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Source folder -> installed package (pyproject.toml's package-dir).
SOURCE_ROOTS = {
    "uavmj": "uavmj",
    "tasks": "uavmj.tasks",
    "agents": "uavmj.agents",
    "benchmarks": "uavmj.benchmarks",
    "assets": "uavmj.assets",
}

#: Package prefix -> layer rank; a module may import ranks <= its own. Longest prefix decides.
LAYERS = {
    "uavmj": 0,  # the root package's __init__: imported before everything, so it stays bare
    "uavmj.assets": 0,
    "uavmj.sim": 1,
    "uavmj.render": 2,  # the render core needs only uavmj.sim; tasks' adapters render frames
    "uavmj.tasks": 3,
    "uavmj.batch": 4,
    "uavmj.agents": 5,
    "uavmj.experiments": 6,
    "uavmj.benchmarks": 7,  # may import anything but the CLI
    "uavmj.cli": 8,
    "uavmj.__main__": 9,
}

#: Third-party packages slow enough to import that they are imported inside functions (seconds
#: of ``python -X importtime`` here: torch 1.2, scipy.stats 0.9, trimesh 0.8; tqdm 0.08 and
#: imageio 0.14 are cheap and imported at the top).
HEAVY = frozenset({"torch", "ray", "matplotlib", "scipy", "trimesh"})
#: Platform-specific modules that fail to import where their library is missing (the GL
#: backend is chosen at run time by MUJOCO_GL), so they too are imported inside functions.
PLATFORM = frozenset({"mujoco.egl", "mujoco.osmesa", "mujoco.glfw", "OpenGL"})


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the imported module, resolved (uavmj.* or a third-party dotted name)
    line: int
    end_line: int
    in_function: bool
    type_only: bool  # under ``if TYPE_CHECKING:``: never executed
    written: str  # the module name as written in the source

    @property
    def internal(self) -> bool:
        return self.target == "uavmj" or self.target.startswith("uavmj.")

    def where(self) -> str:
        return f"{source_file(self.module)}:{self.line}"


@cache
def modules() -> dict[str, Path]:
    """Installed module name -> source file, for every module of the source roots."""
    out = {}
    for folder, package in SOURCE_ROOTS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if any(p == "__pycache__" for p in rel.parts):
                continue
            name = ".".join([package, *parts])
            if folder == "uavmj" and parts and parts[0] in {"tasks", "agents", "benchmarks"}:
                continue  # not a real subfolder of uavmj/; the installed name comes from above
            out[name] = path
    return out


def source_file(module: str) -> str:
    return str(modules()[module].relative_to(ROOT))


def _installed_name(written: str) -> str:
    """Map a source-tree top name (``tasks.rules``) to its installed one (``uavmj.tasks.rules``)."""
    top = written.split(".")[0]
    if top in SOURCE_ROOTS and top != "uavmj":
        return SOURCE_ROOTS[top] + written[len(top) :]
    return written


def _resolve(dotted: str) -> str:
    """The longest known module prefix of an internal dotted name (a name inside a module maps
    to that module); third-party names stay as written."""
    known = modules()
    if not (dotted == "uavmj" or dotted.startswith("uavmj.")):
        return dotted
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        candidate = ".".join(parts[:n])
        if candidate in known:
            return candidate
    return dotted


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _package_of(module: str) -> str:
    path = modules()[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


@cache
def imports_of(module: str) -> tuple[Import, ...]:
    tree = ast.parse(modules()[module].read_text(), filename=str(modules()[module]))
    return collect_imports(module, tree)


def collect_imports(module: str, tree: ast.Module) -> tuple[Import, ...]:
    """Every import statement of ``tree`` (the source of ``module``), resolved."""
    found: list[Import] = []

    def add(node, written: str, target: str, in_function: bool, type_only: bool) -> None:
        found.append(
            Import(
                module=module,
                target=target,
                line=node.lineno,
                end_line=node.end_lineno or node.lineno,
                in_function=in_function,
                type_only=type_only,
                written=written,
            )
        )

    def visit(node: ast.AST, in_function: bool, type_only: bool) -> None:
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(node, alias.name, _resolve(_installed_name(alias.name)), in_function, type_only)
            return
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package_of(module).split(".")
                base = base[: len(base) - (node.level - 1)]
                written = ".".join(base + ([node.module] if node.module else []))
            else:
                written = node.module or ""
            base_name = _installed_name(written)
            for alias in node.names:
                full = f"{base_name}.{alias.name}"
                target = full if full in modules() else _resolve(base_name)
                add(node, written, target, in_function, type_only)
            return
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            in_function = True
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                visit(child, in_function, True)
            for child in node.orelse:
                visit(child, in_function, type_only)
            return
        for child in ast.iter_child_nodes(node):
            visit(child, in_function, type_only)

    visit(tree, False, False)
    return tuple(found)


def all_imports() -> list[Import]:
    return [imp for m in modules() for imp in imports_of(m)]


def layer(module: str) -> tuple[str, int]:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return best, LAYERS[best]


@cache
def heavy_at_top(module: str) -> frozenset[str]:
    """The heavy packages that importing ``module`` loads (module-level imports, transitively)."""
    out: set[str] = set()
    seen: set[str] = set()
    todo = [module]
    while todo:
        m = todo.pop()
        if m in seen or m not in modules():
            continue
        seen.add(m)
        for imp in imports_of(m):
            if imp.in_function or imp.type_only:
                continue
            if imp.internal:
                todo.append(imp.target)
            elif imp.target.split(".")[0] in HEAVY:
                out.add(imp.target.split(".")[0])
    return frozenset(out)


@cache
def comment_lines(module: str) -> frozenset[int]:
    text = modules()[module].read_text()
    lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            lines.add(tok.start[0])
    return frozenset(lines)


# ------------------------------------------------------------------------------- the checks
def layer_violations() -> list[str]:
    out = []
    seen = set()
    for imp in all_imports():
        if (imp.module, imp.line, imp.target) in seen:
            continue
        seen.add((imp.module, imp.line, imp.target))
        if imp.written.split(".")[0] in SOURCE_ROOTS and imp.written.split(".")[0] != "uavmj":
            out.append(
                f"{imp.where()}: imports {imp.written!r}, a source-tree name that is not "
                f"installed; write {_installed_name(imp.written)!r}"
            )
        if not imp.internal:
            continue
        (own, own_rank), (dst, dst_rank) = layer(imp.module), layer(imp.target)
        if dst_rank > own_rank:
            kind = " (under TYPE_CHECKING)" if imp.type_only else ""
            kind += " (inside a function)" if imp.in_function else ""
            out.append(
                f"{imp.where()}: {imp.module} ({own}) imports {imp.target} ({dst}), "
                f"a higher layer{kind}"
            )
    return out


def import_cycles() -> list[list[str]]:
    """Strongly connected components (size > 1, or a self-import) of module-level imports."""
    graph = {m: set() for m in modules()}
    for imp in all_imports():
        if imp.internal and not imp.in_function and not imp.type_only and imp.target in graph:
            graph[imp.module].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = [0]

    def strongconnect(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return components


def function_import_violations() -> list[str]:
    out = []
    seen = set()
    for imp in all_imports():
        if not imp.in_function or (imp.module, imp.line, imp.target) in seen:
            continue
        seen.add((imp.module, imp.line, imp.target))
        top = imp.target.split(".")[0]
        if imp.internal:
            heavy = heavy_at_top(imp.target)
            why = f"{imp.target} loads {', '.join(sorted(heavy))} at import" if heavy else ""
        elif top in HEAVY:
            why = top
        elif any(imp.target == p or imp.target.startswith(p + ".") for p in PLATFORM):
            why = f"{imp.target} is platform-specific"
        else:
            why = ""
        if not why:
            out.append(
                f"{imp.where()}: {imp.module} imports {imp.target} inside a function; only "
                f"{', '.join(sorted(HEAVY))}, a module loading them, or a GL backend is "
                f"imported late"
            )
            continue
        lines = comment_lines(imp.module)
        span = range(imp.line - 1, imp.end_line + 1)
        if not any(n in lines for n in span):
            out.append(
                f"{imp.where()}: {imp.module} imports {imp.target} inside a function ({why}) "
                f"without a comment on its line or the line above saying why"
            )
    return out


def cli_heavy_imports() -> list[str]:
    """Heavy packages that starting the command line (``uavmj --help``) would import."""
    return [
        f"{m} loads {', '.join(sorted(heavy_at_top(m)))} at import"
        for m in ("uavmj.cli", "uavmj.__main__")
        if m in modules() and heavy_at_top(m)
    ]


DESIGN = ROOT / "docs" / "design.md"
_REF = re.compile(
    r"(?P<doc>docs/design\.md|DESIGN(?:\.md)?)"
    r"(?:,?\s*(?:§|section\s+|sections\s+)?(?P<sec>\d+(?:\.\d+)*(?:\s*[-–]\s*\d+(?:\.\d+)*)?))?"
)


def design_sections() -> set[str]:
    """Section numbers of docs/design.md: ``## 3. ...`` -> "3", ``### 3.1 ...`` -> "3.1"."""
    out = set()
    for line in DESIGN.read_text().splitlines():
        m = re.match(r"#{1,6}\s+§?(\d+(?:\.\d+)*)\.?\s", line)
        if m:
            out.add(m.group(1))
    return out


def _expand(sec: str) -> list[str]:
    """ "3.3-3.4" -> ["3.3", "3.4"]; "3.1-3.8" -> 3.1 ... 3.8 (same parent)."""
    parts = [p.strip() for p in re.split(r"[-–]", sec)]
    if len(parts) == 1:
        return parts
    lo, hi = parts
    lo_head, _, lo_last = lo.rpartition(".")
    hi_head, _, hi_last = hi.rpartition(".")
    if lo_head == hi_head and lo_last.isdigit() and hi_last.isdigit():
        prefix = lo_head + "." if lo_head else ""
        return [f"{prefix}{k}" for k in range(int(lo_last), int(hi_last) + 1)]
    return [lo, hi]


def design_references() -> list[tuple[str, int, str, str | None]]:
    """(file, line, the reference as written, section or None) for every reference in code."""
    files = [p for m, p in modules().items()]
    files += sorted((ROOT / "tests").glob("*.py"))
    files += sorted((ROOT / "assets" / "configs").glob("*.toml"))
    out = []
    for path in files:
        if path.resolve() == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            for m in _REF.finditer(line):
                out.append((str(path.relative_to(ROOT)), n, m.group(0).strip(), m.group("sec")))
    return out


def dangling_design_references() -> list[str]:
    sections = design_sections()
    out = []
    for file, n, text, sec in design_references():
        if sec is None:
            continue
        missing = [s for s in _expand(sec) if s not in sections]
        if missing:
            out.append(f"{file}:{n}: {text!r} names section {', '.join(missing)}, not in docs")
    return out


def old_style_design_references() -> list[str]:
    return [
        f"{file}:{n}: {text!r} refers to DESIGN.md (outside the repository); write "
        f"'docs/design.md §N'"
        for file, n, text, _ in design_references()
        if not text.startswith("docs/design.md")
    ]


# ------------------------------------------------------------------------------- the tests
def test_every_source_root_is_mapped():
    names = modules()
    for package in SOURCE_ROOTS.values():
        assert package in names, f"{package} has no __init__.py"
    for name in names:
        layer(name)  # raises if a module is outside every layer


def test_the_checker_sees_function_level_and_type_checking_imports():
    src = (
        "import os\nfrom typing import TYPE_CHECKING\nfrom . import lidar\n"
        "if TYPE_CHECKING:\n    from uavmj.tasks import rules\n"
        "class C:\n    import numpy\n"
        "def f():\n    import torch  # torch: keep the CLI fast\n"
        "    from tasks.stages import STAGES\n"
    )
    found = {i.target: i for i in collect_imports("uavmj.sim.config", ast.parse(src))}
    assert not found["os"].in_function and not found["numpy"].in_function
    assert found["uavmj.sim.lidar"].written == "uavmj.sim"
    assert found["uavmj.tasks.rules"].type_only
    assert found["torch"].in_function and found["uavmj.tasks.stages"].in_function
    assert found["uavmj.tasks.stages"].written == "tasks.stages"
    assert _expand("3.3-3.4") == ["3.3", "3.4"] and _expand("3.1-3.8")[-1] == "3.8"
    assert layer("uavmj.sim.config") == ("uavmj.sim", 1)
    assert layer("uavmj.benchmarks.bench_batch") == ("uavmj.benchmarks", 7)
    assert "torch" in heavy_at_top("uavmj.agents.networks")


def test_layer_order():
    bad = layer_violations()
    assert not bad, f"{len(bad)} imports break the layer order (docs/design.md §1):\n" + "\n".join(
        bad
    )


def test_no_import_cycles():
    cycles = import_cycles()
    assert not cycles, "module-level import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_function_level_imports_are_heavy_and_explained():
    bad = function_import_violations()
    assert not bad, f"{len(bad)} function-level imports (docs/design.md §1):\n" + "\n".join(bad)


def test_the_command_line_starts_without_torch_ray_matplotlib():
    bad = cli_heavy_imports()
    assert not bad, "\n".join(bad)


def test_design_references_name_existing_sections():
    bad = dangling_design_references()
    assert not bad, "\n".join(bad)


def test_design_references_point_into_the_repository():
    bad = old_style_design_references()
    assert not bad, f"{len(bad)} references to DESIGN.md:\n" + "\n".join(bad)


#: the longest a source file may be (outside tests/ and benchmarks/): one job a file
MAX_SOURCE_LINES = 600


def test_no_source_file_is_over_600_lines():
    long = []
    for folder in ("uavmj", "agents", "tasks", "assets"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            n = len(path.read_text().splitlines())
            if n > MAX_SOURCE_LINES:
                long.append(f"{path.relative_to(ROOT)}: {n} lines")
    assert not long, f"over {MAX_SOURCE_LINES} lines: " + "; ".join(long)
