"""The hooks a regime plugin may implement. Each receives a `register` callback.

A plugin is a module (or object) exposed through the `regime` entry-point group; it
implements any subset of these hooks with `@regime.hookimpl`. `register(name, target)` takes
a component name and either the class itself or a lazy ``"package.module:Class"`` string,
imported only when a matrix uses it (so `regime plugins` stays fast with torch-heavy plugins);
`register(Class)` takes the name from the class. `extra="x"` marks a component that needs
its distribution's optional extra `x` (core/registry.py); `default=True` makes it its kind's
default, used where a matrix or command names none (`Registry.default`). A matrix set's
target is a list of matrix files instead of a class (`regime_register_matrices`).
New keyword arguments may be added to these hooks; pluggy passes each implementation only
the arguments it names, so old plugins keep working.
"""

import pluggy

PROJECT = "regime"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def regime_register_domains(register):
    """Register Environment classes: ``register("maniskill", "pkg.mod:SharedWorkspace")``."""


@hookspec
def regime_register_partners(register):
    """Register PartnerPolicy classes: ``register("helper", target, domain="maniskill")``;
    names are scoped by domain."""


@hookspec
def regime_register_detectors(register):
    """Register Detector classes: ``register("ua-tom", "pkg.mod:UAToM")``."""


@hookspec
def regime_register_adapters(register):
    """Register Adapter classes that turn a belief into the ego's strategy."""


@hookspec
def regime_register_backbones(register):
    """Register Backbone classes: frozen feature extractors o_t -> z_t."""


@hookspec
def regime_register_metrics(register):
    """Register Metric classes: per-episode values computed while an episode is stored."""


@hookspec
def regime_register_tables(register):
    """Register table builders for `regime table --table NAME`: callables
    ``build(results, **options) -> regime.core.tables.Table``."""


@hookspec
def regime_register_plots(register):
    """Register figure builders for `regime plot NAME`: callables
    ``build(results, out_dir, **options) -> list[pathlib.Path]``; one that takes
    ``formats`` gives `regime report` SVG (``formats=["svg"]``), else its PNG is used."""


@hookspec
def regime_register_commands(register):
    """Register CLI commands: ``register("report", "pkg.mod:report")``, a function typer
    makes `regime report` of (its docstring the help, its annotated parameters the
    options), or a ``typer.Typer`` whose commands become `regime NAME COMMAND`. Listing the
    commands (`regime --help`) imports every target's module, so keep heavy imports inside
    the command's body."""


@hookspec
def regime_register_matrices(register):
    """Register named sets of matrix files, e.g. ``register("protocols", [path, ...],
    default=True)``: the target is a non-empty list of paths to matrix YAML files (absolute,
    e.g. from the plugin's ``__file__``), or a lazy ``"pkg.mod:NAME"`` naming such a list.
    The default set is what the bench commands that project whole matrices (`regime bench
    cost`, `bench matrix`, `bench store`) read when given no MATRICES; `--matrix-set NAME`
    picks another."""
