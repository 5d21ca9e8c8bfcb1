"""The command hook (`regime_register_commands`): a plugin's commands show in `regime --help`
and run; one that is broken is listed as broken and every other command works."""

import json
import re
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from regime.cli import app

runner = CliRunner()
DOCS = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def documented(path: str) -> str:
    """The code block docs/plugins.md gives for the file `path` of its command example."""
    (code,) = re.findall(rf"^`{re.escape(path)}`:\n\n```python\n(.*?)^```", DOCS.read_text(),
                         re.M | re.S)
    return code


def names_dist(fake_dist):
    """The documented example, installed as a fake distribution."""
    fake_dist("regime-names", {
        "regime_names/__init__": documented("regime-names/regime_names/__init__.py"),
        "regime_names/cli": documented("regime-names/regime_names/cli.py"),
    }, {"names": "regime_names"})


GROUP = """
import typer

from regime import hookimpl

tools = typer.Typer(help="Small tools.")


@tools.command()
def echo(word: str) -> None:
    \"\"\"Print WORD.\"\"\"
    typer.echo(word)


@tools.command()
def shout(word: str) -> None:
    \"\"\"Print WORD in capitals.\"\"\"
    typer.echo(word.upper())


@hookimpl
def regime_register_commands(register):
    register("tools", tools)
"""


def test_the_documented_command_shows_in_help_runs_and_is_listed(fake_dist):
    names_dist(fake_dist)
    help_text = runner.invoke(app, ["--help"]).stdout
    assert "names" in help_text and "Print the registered components" in help_text
    result = runner.invoke(app, ["names", "--kind", "adapter"])
    assert result.exit_code == 0, result.output
    assert "belief" in result.stdout.split()
    rows = {(r["kind"], r["name"]): r for r in json.loads(
        runner.invoke(app, ["plugins", "--json"]).stdout)}
    assert rows["command", "names"]["provider"] == "regime-names"
    assert rows["command", "names"]["status"] == "ok"
    assert rows["command", "report"]["plugin"] == "paper"


def test_a_typer_group_becomes_a_command_group(fake_dist):
    fake_dist("regime-tools", {"regime_tools": GROUP}, {"tools": "regime_tools"})
    assert "Small tools." in runner.invoke(app, ["--help"]).stdout
    assert runner.invoke(app, ["tools", "shout", "hi"]).stdout.strip() == "HI"
    assert runner.invoke(app, ["tools", "echo", "hi"]).stdout.strip() == "hi"


def test_broken_command_plugins_are_listed_and_every_other_command_works(fake_dist):
    names_dist(fake_dist)
    fake_dist("regime-gone", {"regime_gone": "raise ImportError('needs libgone')\n"},
              {"gone": "regime_gone"})
    fake_dist("regime-lost", {"regime_lost": """
        from regime import hookimpl

        @hookimpl
        def regime_register_commands(register):
            register("lost", "regime_lost_cli:lost")  # no such module
            register("run", "regime_lost:regime_register_commands")  # a core command's name
        """}, {"lost": "regime_lost"})
    listed = runner.invoke(app, ["plugins", "--json"])
    assert listed.exit_code == 1
    rows = {(r["kind"], r["name"]): r for r in json.loads(listed.stdout)}
    assert rows["plugin", "gone"]["status"].startswith("error: failed to import: ImportError")
    assert rows["command", "lost"]["status"].startswith(
        "error: ModuleNotFoundError: No module named 'regime_lost_cli'")
    assert rows["command", "run"]["status"] == "error: 'run' is the name of a core command"
    help_text = runner.invoke(app, ["--help"])
    assert help_text.exit_code == 0 and "names" in help_text.stdout
    assert "lost" not in help_text.stdout
    result = runner.invoke(app, ["lost"])
    assert result.exit_code == 2
    assert "command 'lost' from regime-lost 1.0: error: ModuleNotFoundError" in result.stderr
    assert runner.invoke(app, ["names"]).exit_code == 0
    assert "Run every cell of MATRIX" in runner.invoke(app, ["run", "--help"]).stdout


def test_help_lists_plugin_commands_without_importing_torch_or_a_simulator():
    code = (
        "import sys\n"
        "from regime.cli import app\n"
        "try:\n"
        "    app(['--help'])\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "heavy = {'torch', 'mani_skill', 'sapien', 'overcooked_ai_py', 'matplotlib'}\n"
        "assert not heavy & set(sys.modules), heavy & set(sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "report" in result.stdout and "reproduce" in result.stdout
