"""The house plan: each layer imports only layers below it, read from the source itself."""

from __future__ import annotations

import ast
from pathlib import Path

import mjcf_builder
import policies
import roach_design
import search

# bottom to top; a module belongs to the longest prefix that matches it
LAYERS = [
    ("roach_design.core",),
    ("mjcf_builder",),
    ("roach_design.sim",),
    ("policies",),
    ("roach_design.evaluation",),
    ("search",),
    ("roach_design.cli", "roach_design.bench"),
]
PACKAGES = (roach_design, mjcf_builder, policies, search)
HEAVY = ("torch", "optuna")


def _layer(module: str) -> int | None:
    best, level = -1, None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best:
                best, level = len(p), i
    if module == "roach_design":  # the package's __init__ re-exports the core only
        return 0
    return level


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        root = Path(pkg.__file__).parent
        for f in root.rglob("*.py"):
            rel = f.relative_to(root.parent).with_suffix("")
            name = ".".join(rel.parts).removesuffix(".__init__")
            out[name] = f
    return out


def _imports(path: Path) -> list[tuple[str, int, bool, str]]:
    """(module, line, inside a function, source line) for every import of the file."""
    text = path.read_text()
    lines = text.splitlines()
    tree = ast.parse(text)
    found = []

    def visit(node: ast.AST, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, in_func, lines[child.lineno - 1]) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.append((child.module, child.lineno, in_func, lines[child.lineno - 1]))
            visit(child, inner)

    visit(tree, False)
    return found


def test_every_module_has_a_layer() -> None:
    missing = [m for m in _modules() if _layer(m) is None]
    assert not missing, f"modules outside the house plan: {missing}"


def test_no_layer_imports_a_higher_one() -> None:
    wrong = []
    for name, path in _modules().items():
        own = _layer(name)
        for module, line, _, _ in _imports(path):
            target = _layer(module)
            if target is not None and target > own:
                wrong.append(f"{path}:{line} {name} (layer {own}) imports {module} (layer {target})")
    assert not wrong, "\n".join(wrong)


def test_builder_never_imports_torch_or_optuna() -> None:
    for name, path in _modules().items():
        if name.startswith("mjcf_builder") or name.startswith("roach_design.core"):
            heavy = [m for m, *_ in _imports(path) if m.split(".")[0] in HEAVY]
            assert not heavy, f"{name} imports {heavy}"


def test_function_level_project_imports_say_why() -> None:
    """Only to keep a heavy dependency out of a light command, with a ``# lazy:`` reason."""
    silent = []
    for path in _modules().values():
        for module, line, in_func, source in _imports(path):
            if in_func and _layer(module) is not None and "# lazy:" not in source:
                previous = path.read_text().splitlines()[line - 2]
                if "# lazy:" not in previous:
                    silent.append(f"{path}:{line} {source.strip()}")
    assert not silent, "function-level imports of the project without a '# lazy:' reason:\n" + "\n".join(silent)


def test_a_lower_layer_importing_a_higher_one_is_caught(tmp_path) -> None:
    """The check itself can fail: a builder module that imports the search layer is flagged."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from search.study import run\n    return run\n")
    (module, _, in_func, _), = _imports(bad)
    assert module == "search.study" and in_func and _layer(module) > _layer("mjcf_builder.bad")


def _fresh(code: str, modules: tuple[str, ...]) -> tuple[str, list[str]]:
    """``code``'s output in a fresh interpreter, and which of ``modules`` it left imported."""
    import subprocess
    import sys

    marker = "--- loaded:"
    probe = f"{code}\nimport sys\nprint({marker!r}, [m for m in {modules!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    text, _, loaded = out.rpartition(marker)
    return text, ast.literal_eval(loaded.strip())


def test_the_command_list_imports_no_command_and_says_what_each_command_says() -> None:
    """``roach-design --help`` reads the one-line helps from source: the same lines, no import."""
    import click

    from roach_design.cli import COMMANDS, main

    out, loaded = _fresh("from click.testing import CliRunner; from roach_design.cli import main; "
                         "print(CliRunner().invoke(main, ['--help']).output)",
                         ("torch", "optuna", "mujoco", "dm_control", "matplotlib"))
    assert loaded == [] and all(f"  {name} " in out for name in COMMANDS), (loaded, out)
    for width in (60, 100):  # the listing equals click's own, which imports every command
        ctx = click.Context(main)
        ours, clicks = click.HelpFormatter(width=width), click.HelpFormatter(width=width)
        main.format_commands(ctx, ours)
        click.Group.format_commands(main, ctx, clicks)
        assert ours.getvalue() == clicks.getvalue() and clicks.getvalue().count("\n") > len(COMMANDS)


def test_the_study_commands_that_train_nothing_load_without_torch() -> None:
    """Reading a spec and a study (status, report, dashboard) needs no torch: 1.8 s of every such call."""
    _, loaded = _fresh("import roach_design.cli.study, search.spec, search.report",
                       ("torch", "policies.trpo", "policies.checkpoint"))
    assert loaded == [], loaded
