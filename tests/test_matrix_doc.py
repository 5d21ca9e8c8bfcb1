"""docs/matrix.md is what `regime docs matrix` writes from the schema today, and the schema
describes every field it documents."""

from pathlib import Path

from typer.testing import CliRunner

from regime.cli import app
from regime.core.matrix import Matrix
from regime.core.matrixdoc import models

DOC = Path(__file__).resolve().parent.parent / "docs" / "matrix.md"


def test_docs_matrix_md_is_generated_from_the_schema():
    result = CliRunner().invoke(app, ["docs", "matrix"])
    assert result.exit_code == 0, result.output
    assert result.stdout == DOC.read_text(), (
        "docs/matrix.md is stale against core/matrix/schema.py (or experiments/showcase.yaml): "
        "regenerate it with `regime docs matrix > docs/matrix.md`")


def test_every_matrix_field_has_a_description():
    missing = [f"{model.__name__}.{name}" for model in models(Matrix)
               for name, info in model.model_fields.items() if not info.description]
    assert not missing, ("give these fields Field(description=...) in core/matrix/schema.py: "
                         f"{missing}")
