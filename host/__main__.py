"""``python -m hairocl.host MANIFEST``: the same as ``hairocl batch MANIFEST``."""

from .cli import batch

if __name__ == "__main__":  # pragma: no cover
    batch(prog_name="python -m hairocl.host")
