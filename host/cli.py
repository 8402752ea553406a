"""``hairocl batch``: the batch host's subcommand, registered with the hairocl command
line through the ``hairocl.commands`` entry point (pyproject.toml), and runnable as
``python -m hairocl.host``."""

from __future__ import annotations

import sys
from pathlib import Path

import click


def _fail(msg: str) -> None:
    click.secho(f"error: {msg}", fg="red", err=True)
    sys.exit(2)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("manifest", type=click.Path(path_type=Path))
@click.option("--ray", "ray_address", help="Run on a Ray cluster: 'auto' or its address.")
@click.option("--device", help="Device(s) of the local workers, comma-separated "
                               "(default: every GPU, else the default device).")
@click.option("--workers", type=int, help="Local workers (Ray: actors); devices repeat to fill.")
@click.option("--retries", type=int, help="Attempts after a failure (default: the manifest's, 2).")
def batch(manifest: Path, ray_address, device, workers, retries) -> None:
    """Reconstruct every capture of MANIFEST.toml, one worker per device; finished ones are
    skipped, failed ones retried (not when the capture, config or OUT is at fault); exits
    non-zero if any capture failed."""
    from . import ManifestError, default_devices, load_manifest, run_batch, summary_table
    try:
        m = load_manifest(manifest)
    except ManifestError as exc:
        _fail(str(exc))
    if ray_address:
        devs = [device] * workers if workers else None
        outcomes = run_batch(m, "ray", devs, ray_address, retries)
    else:
        outcomes = run_batch(m, "local", default_devices(device, workers), None, retries)
    click.echo(summary_table(outcomes))
    if any(o.status == "failed" for o in outcomes):
        sys.exit(1)
