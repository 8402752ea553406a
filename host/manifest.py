"""MANIFEST.toml: the captures of a batch.

    retries = 2                 # optional: further attempts after a failure (default 2)
    [[capture]]
    path = "captures/take01"    # relative paths are relative to the manifest
    out = "results/take01"
    config = "fine.toml"        # optional TOML parameters
    spread = true               # optional: spread this capture's hairs over every device
    [capture.set]               # optional overrides, as --set takes them
    "growth.max_length" = 0.4
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from hairocl.config import Config, ConfigError
from hairocl.errors import PathError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = {"path", "out", "config", "set", "spread"}


class ManifestError(PathError):
    """A manifest that cannot be run, naming the file and the fault."""


@dataclass
class Job:
    """One capture of a batch."""

    index: int
    path: Path
    out: Path
    config_path: Path | None = None
    overrides: dict = field(default_factory=dict)
    spread: bool = False

    @property
    def name(self) -> str:
        return self.path.name

    def config(self) -> Config:
        return Config.load(self.config_path).with_overrides(self.overrides)


@dataclass
class Manifest:
    path: Path
    jobs: list[Job]
    retries: int = 2


def load_manifest(path: str | Path) -> Manifest:
    """Parse and check a manifest: every capture table complete, outputs distinct, configs valid."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ManifestError(path, "file is missing") from None
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(path, f"not valid TOML ({exc})") from None
    base = path.parent
    top_unknown = sorted(set(data) - {"retries", "capture"})
    if top_unknown:   # 'retry = 5' must not silently run with the default
        raise ManifestError(path, f"unknown key '{top_unknown[0]}' (known: capture, retries)")
    tables = data.get("capture")
    if not isinstance(tables, list) or not tables:
        raise ManifestError(path, "no [[capture]] tables")
    retries = data.get("retries", 2)
    if not isinstance(retries, int) or retries < 0:
        raise ManifestError(path, f"retries = {retries!r}: expected a whole number >= 0")
    jobs, outs = [], {}
    for i, t in enumerate(tables):
        where = f"[[capture]] #{i + 1}"
        unknown = set(t) - KEYS
        if unknown:
            raise ManifestError(path, f"{where}: unknown key '{sorted(unknown)[0]}' "
                                      f"(known: {', '.join(sorted(KEYS))})")
        for key in ("path", "out"):
            if not isinstance(t.get(key), str):
                raise ManifestError(path, f"{where}: '{key}' (a path) is missing")
        job = Job(i, (base / t["path"]).resolve(), (base / t["out"]).resolve(),
                  (base / t["config"]).resolve() if "config" in t else None,
                  dict(t.get("set", {})), bool(t.get("spread", False)))
        if not isinstance(job.overrides, dict):
            raise ManifestError(path, f"{where}: 'set' must be a table")
        if job.out in outs:
            raise ManifestError(path, f"{where}: out = {t['out']!r} is also capture "
                                      f"#{outs[job.out] + 1}'s")
        outs[job.out] = i
        try:
            job.config()
        except ConfigError as exc:
            raise ManifestError(path, f"{where}: {exc}") from None
        jobs.append(job)
    return Manifest(path, jobs, retries)
