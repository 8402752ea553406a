"""The batch host: many reconstructions, and the hair batches of one, over every OpenCL
device of a machine (one worker process per device) or of a Ray cluster (one actor per
GPU), with resumable, atomic outputs (see DESIGN.md)."""

from .batch import Outcome, default_devices, run_batch, summary_table
from .manifest import Job, Manifest, ManifestError, load_manifest

__all__ = ["Outcome", "default_devices", "run_batch", "summary_table", "Job", "Manifest",
           "ManifestError", "load_manifest"]
