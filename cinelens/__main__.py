"""``python -m cinelens`` runs the command-line interface."""

from cinelens.cli import main

if __name__ == "__main__":
    main()
