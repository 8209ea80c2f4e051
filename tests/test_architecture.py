"""The layering of docs/architecture.md: no module of betrans imports, at its top or inside a
function, a module that imports it back (directly or through others)."""

import ast
from pathlib import Path

import betrans

SRC = Path(betrans.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in SRC.rglob("*.py"):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imported(node: ast.AST, package: str) -> list[str]:
    """The dotted names an import statement reads (``from X import y``: X and X.y)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:
        stem = package.split(".")[: len(package.split(".")) - node.level + 1]
        base = ".".join([*stem, base] if base else stem)
    return [base, *(f"{base}.{a.name}" for a in node.names)]


def import_graph() -> dict[str, set[str]]:
    """Module -> the betrans modules it imports anywhere in its body (a package counts only
    where none of its submodules is named)."""
    mods = _modules()

    def owner(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        hits: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            names = {owner(n) for n in _imported(node, package) if n.startswith("betrans")}
            names -= {None, mod}
            hits |= {n for n in names if not any(o.startswith(n + ".") for o in names)}
        graph[mod] = hits
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_finds_a_cycle_where_there_is_one():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_one_that_imports_it_back():
    graph = import_graph()
    assert len(graph) > 40 and "betrans.training" in graph["betrans.cli.train"]
    assert "betrans.datasets" in graph["betrans.training.evaluation"]
    assert cycles(graph) == []


def test_every_option_of_a_config_is_documented_by_its_attribute_docstring() -> None:
    """One convention for the fields users set (the text ``--help``, ``betrans methods`` and
    ``betrans partners`` print): an attribute docstring right below each field, none empty."""
    import dataclasses

    from betrans.agents.sac import SACConfig
    from betrans.envs.config import CoPassConfig
    from betrans.experiments.presets import Profile
    from betrans.humans.biased import BiasedOptions
    from betrans.latents.betrans.config import BeTransConfig
    from betrans.latents.gpt import GPTConfig
    from betrans.latents.lili import LILIConfig
    from betrans.methods import Method
    from betrans.partners import PartnerKind
    from betrans.training.config import TrainConfig

    configs = (SACConfig, CoPassConfig, Profile, BiasedOptions, BeTransConfig, GPTConfig)
    for cls in (*configs, LILIConfig, Method, PartnerKind, TrainConfig):
        tree = ast.parse(Path(__import__("inspect").getsourcefile(cls)).read_text())
        node = next(
            n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == cls.__name__
        )
        body = node.body
        documented = {
            f.target.id
            for f, nxt in zip(body, body[1:], strict=False)
            if isinstance(f, ast.AnnAssign)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
            and nxt.value.value.strip()
        }
        names = {f.name for f in dataclasses.fields(cls)}
        assert names <= documented, f"{cls.__name__}: {sorted(names - documented)} undocumented"
