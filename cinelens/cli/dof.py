"""``cinelens dof``: the depth-of-field calculator (placeholder until the optics land)."""

from cinelens.cli.app import app


@app.command("dof")
def dof() -> None:
    """Depth of field: hyperfocal distance, near and far limits."""
