"""``python -m flexinspect`` runs the CLI."""

from flexinspect.cli import main

main(prog_name="flexinspect")
