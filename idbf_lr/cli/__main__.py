"""``python -m idbf_lr.cli``: the ``idbf-lr`` command."""

from idbf_lr.cli import main

if __name__ == "__main__":
    main()
