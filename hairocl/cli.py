"""The ``hairocl`` command line. A subcommand appears here only once it works."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .errors import CaptureError, PathError


def synth_looks() -> list[str]:
    """The renderer's named looks (hairocl.synth.looks), for --look's choices."""
    from .synth.looks import LOOKS
    return list(LOOKS)


def _fail(msg: str) -> None:
    click.secho(f"error: {msg}", fg="red", err=True)
    sys.exit(2)


PLUGIN_GROUP = "hairocl.commands"   # entry points that add subcommands (the batch host's)


class _Commands(click.Group):
    """hairocl's own subcommands, and those other packages register under PLUGIN_GROUP
    (``hairocl batch`` comes from hairocl.host this way: the library never imports the
    host), loaded only when named."""

    @staticmethod
    def _plugins() -> dict:
        from importlib.metadata import entry_points
        return {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP)}

    def list_commands(self, ctx) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._plugins()))

    def get_command(self, ctx, name):
        cmd = super().get_command(ctx, name)
        if cmd is None and name in self._plugins():
            cmd = self._plugins()[name].load()
        return cmd


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="hairocl")
def main() -> None:
    """hairocl: animated 3D hair strands from synchronized multi-view video (OpenCL)."""


@main.command()
@click.option("--check", is_flag=True, help="Build and run a probe kernel on each device.")
def devices(check: bool) -> None:
    """List OpenCL platforms and devices (the index is what --device takes)."""
    from .device import choose_device, list_devices, probe
    rows = list_devices()
    if not rows:
        _fail("no OpenCL device found: install PoCL (pip install 'pyopencl[pocl]') or a driver")
    try:
        default = choose_device()
        default_name = default.name.strip()
    except LookupError as exc:
        default_name = f"none ({exc})"
    for r in rows:
        line = r.describe()
        if check:
            try:
                err = probe(str(r.index))
                line += f"  probe max error {err:.1e} {'ok' if err < 1e-5 else 'FAILED'}"
            except Exception as exc:  # report, keep listing
                line += f"  probe FAILED: {str(exc).splitlines()[0]}"
        click.echo(line)
    click.echo(f"default: {default_name}  (choose with --device INDEX|NAME or PYOPENCL_CTX)")
    from .pocl_cpu import prepare
    cpu = prepare()
    if cpu:
        click.echo(f"PoCL builds for {cpu}: its LLVM does not know this CPU "
                   f"(hairocl.pocl_cpu; HAIROCL_POCL_CPU=off to use the bundled PoCL as is)")


@main.command()
@click.argument("capture", type=click.Path(path_type=Path))
def info(capture: Path) -> None:
    """Validate a capture and print a summary of it."""
    from .capture import load_capture
    try:
        cap = load_capture(capture)
        text = cap.summary()
    except CaptureError as exc:
        _fail(str(exc))
    click.echo(text)


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--preset", type=click.Choice(["small", "paper"]), default="small", show_default=True)
@click.option("--hairs", type=int, help="Number of strands (preset's by default).")
@click.option("--frames", type=int, help="Number of frames.")
@click.option("--style", type=click.Choice(["straight", "wavy", "curly", "long", "bangs", "ponytail"]),
              help="Groom style.")
@click.option("--rig", type=click.Choice(["paper", "ring"]), help="Camera rig.")
@click.option("--cameras", type=int, help="Number of cameras.")
@click.option("--size", type=str, help="Image size WxH, e.g. 640x480.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--strand-phase", type=float, help="How independently neighbouring strands move "
              "(each strand's share of its own gust phase; presets 0.3, 0 = one coherent wave).")
@click.option("--head", "head_mesh", type=click.Path(exists=True, path_type=Path),
              help="Head mesh (OBJ/PLY/.tfxmesh) instead of the ellipsoid: metres, +z up, face "
                   "towards -y, or with --groom in the groom's units and axes.")
@click.option("--groom", "grooms", multiple=True, type=click.Path(path_type=Path),
              help="A groom made elsewhere (TressFX .tfx, .hair, USD curves, OBJ/PLY polylines); "
                   "repeat for the layers of one groom.")
@click.option("--units", default="m", show_default=True,
              help="The groom's and head's units: m, cm, mm or metres per unit.")
@click.option("--up", default="+z", show_default=True, help="The groom's up axis.")
@click.option("--face", default="-y", show_default=True, help="The direction the groom's face looks.")
@click.option("--follow", type=int, default=0, show_default=True,
              help="Follow hairs interpolated beside each strand of the groom.")
@click.option("--look", type=click.Choice(sorted(synth_looks())), default="classic",
              show_default=True, help="Hair and skin colours, lighting and camera faults.")
@click.option("--withhold-masks", is_flag=True,
              help="Write the true masks to groundtruth/masks/ instead of masks/ (keying runs).")
@click.option("--sheet/--no-sheet", default=True, show_default=True,
              help="Also write a contact sheet of frame 0 (OUT/contact_sheet.png).")
@click.option("--workers", type=click.IntRange(min=1),
              help="Render processes at a time (default: one per CPU); fewer use less memory.")
def synth(out: Path, preset: str, hairs, frames, style, rig, cameras, size, seed, strand_phase,
          head_mesh, grooms, units, up, face, follow, look, withhold_masks, sheet,
          workers) -> None:
    """Make a synthetic capture with ground truth in OUT."""
    import time
    from . import synth as synth_mod
    width = height = None
    if size:
        try:
            width, height = (int(v) for v in size.lower().split("x"))
        except ValueError:
            _fail(f"--size '{size}' is not WxH")
    t0 = time.perf_counter()
    try:
        path = synth_mod.make_capture(out, preset, hairs=hairs, frames=frames, style=style,
                                      rig=rig, cameras=cameras, width=width, height=height,
                                      seed=seed, strand_phase=strand_phase,
                                      head_mesh=head_mesh, groom=list(grooms) or None,
                                      units=units, up=up, face=face, follow=follow, look=look,
                                      withhold_masks=withhold_masks, workers=workers)
    except (ValueError, synth_mod.WorkerDied) as exc:
        _fail(str(exc))
    dt = time.perf_counter() - t0
    click.echo(f"synthetic capture written to {path} in {dt:.1f} s")
    if sheet:
        from .capture import load_capture
        from .preview import contact_sheet
        cs = contact_sheet(load_capture(path), path / "contact_sheet.png")
        click.echo(f"contact sheet: {cs}")


@main.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--frame", type=int, default=0, show_default=True, help="Frame index (from 0).")
@click.option("--labels", is_flag=True, help="Show the capture's masks beside each view.")
@click.option("--columns", type=int, default=4, show_default=True)
def sheet(capture: Path, out: Path, frame: int, labels: bool, columns: int) -> None:
    """Write a contact sheet of every camera's view of one frame to OUT (PNG)."""
    from .capture import load_capture
    from .preview import contact_sheet
    try:
        cap = load_capture(capture)
        if not 0 <= frame < cap.n_frames:
            _fail(f"--frame {frame}: the capture has frames 0..{cap.n_frames - 1}")
        click.echo(contact_sheet(cap, out, frame, columns, labels=labels))
    except CaptureError as exc:
        _fail(str(exc))


@main.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--config", "config_path", type=click.Path(path_type=Path), help="TOML parameters.")
@click.option("--set", "overrides", multiple=True, help="section.key=value, repeatable.")
@click.option("--device", help="OpenCL device: index or name substring (see hairocl devices).")
def maps(capture: Path, out: Path, config_path, overrides, device) -> None:
    """Write labels and orientation maps (EXR: theta, variance, confidence) for CAPTURE."""
    import time
    from .capture import load_capture
    from .config import Config, ConfigError
    from .maps import write_maps
    try:
        cfg = Config.load(config_path).with_overrides(list(overrides))
        cap = load_capture(capture)
    except (CaptureError, ConfigError) as exc:
        _fail(str(exc))
    t0 = time.perf_counter()
    write_maps(cap, out, cfg, device)
    click.echo(f"maps written to {out}/maps and {out}/masks in {time.perf_counter() - t0:.1f} s")


@main.command()
@click.argument("capture", type=click.Path(path_type=Path))
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--config", "config_path", type=click.Path(path_type=Path), help="TOML parameters.")
@click.option("--set", "overrides", multiple=True, help="section.key=value, repeatable.")
@click.option("--device", help="OpenCL device: index or name substring (see hairocl devices).")
@click.option("--force", is_flag=True, help="Replace the results of another capture in OUT.")
def reconstruct(capture: Path, out: Path, config_path, overrides, device, force) -> None:
    """Reconstruct animated strands of CAPTURE into OUT (DESIGN.md's result folder).

    Running it again on the same OUT reuses every stage whose inputs and parameters are
    unchanged, and resumes growth from its last checkpoint.
    """
    import time
    from .capture import load_capture
    from .config import Config, ConfigError
    from .reconstruct import reconstruct as run
    try:
        cfg = Config.load(config_path).with_overrides(list(overrides))
        cap = load_capture(capture)
    except (CaptureError, ConfigError) as exc:
        _fail(str(exc))
    t0 = time.perf_counter()
    try:
        strands = run(cap, cfg, device, out=out, force=force)
    except (PathError, ValueError) as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(_os_message(exc, out))
    rep = strands.report
    click.echo(f"{rep['hairs_kept']} hairs ({_noise_note(rep)}) over "
               f"{cap.n_frames} frames in {time.perf_counter() - t0:.1f} s -> {out}")
    reasons = sorted(rep.get("stop_reasons", {}).items(), key=lambda kv: -kv[1])
    total = sum(c for _, c in reasons)
    if total:
        click.echo("hairs stopped: " + ", ".join(
            f"{n.replace('_', ' ')} {100 * c / total:.0f}%" for n, c in reasons[:2] if c)
            + f"; stubs under 1 cm: {100 * rep.get('stub_share', 0):.0f}% of kept hairs")
    if (out / "previews").is_dir():
        click.echo(f"previews: {out / 'previews'}")


def _noise_note(rep: dict) -> str:
    """How many hairs noise removal took, or, where it was off, the threshold the paper's
    rule would apply (for `hairocl export --max-noise`)."""
    if rep.get("noise_threshold") is not None:
        return f"{rep['hairs_removed_noise']} removed as noisy"
    auto = rep.get("noise_threshold_auto")
    if auto is None:
        return "none removed as noisy"
    k = rep.get("config", {}).get("noise", {}).get("mad_k", 3.0)
    return f"none removed as noisy; export --max-noise {auto:.3g} would apply median + {k:g} MAD"


def _os_message(exc: OSError, where: Path) -> str:
    """A file system failure as 'path: reason' (the disk is full, permission denied, ...)."""
    path = exc.filename or where
    return f"{path}: {exc.strerror or exc} (files already written are intact)"


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--format", "formats", multiple=True, default=("usd", "hair", "data", "ply"),
              type=click.Choice(["usd", "hair", "data", "ply"]), show_default=True,
              help="What to write (repeatable).")
@click.option("--frames", "frame_spec", help="Frames, e.g. 0-29 or 0,5,10 (default: all).")
@click.option("--max-noise", type=float, help="Keep hairs with E_N at most this (default: as run).")
@click.option("--to", "dest", type=click.Path(path_type=Path), help="Write here instead of OUT.")
def export(out: Path, formats, frame_spec, max_noise, dest) -> None:
    """Re-export the strands in OUT, optionally with another noise threshold (no recomputing)."""
    from .export import parse_frames
    from .strands import load_all_strands, load_strands
    try:
        s = load_strands(out) if max_noise is None else load_all_strands(out)
    except (FileNotFoundError, ValueError) as exc:
        _fail(str(exc))
    try:
        frames = parse_frames(frame_spec, s.n_frames)
    except ValueError as exc:
        _fail(str(exc))
    if max_noise is not None and not max_noise >= 0:   # NaN fails this too
        _fail(f"--max-noise {max_noise}: expected a number >= 0 (E_N is never negative)")
    if max_noise is not None:
        s = s.select(s.noise <= max_noise)
        s.report.update({"noise_threshold": max_noise, "hairs_kept": len(s)})
    if len(frames) < s.n_frames:
        s = s.take_frames(frames)
    s.report.pop("outputs_hash", None)      # OUT no longer holds what reconstruct wrote
    s.report["export"] = {"formats": list(formats), "frames": frame_spec or "all",
                          "max_noise": max_noise}
    dest = dest or out
    try:
        s.save(dest, formats=tuple(formats), report=True)
    except OSError as exc:
        _fail(_os_message(exc, dest))
    click.echo(f"{len(s)} hairs, frames {frames[0]}..{frames[-1]} ({len(frames)}): "
               f"{', '.join(formats)} -> {dest}")


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.argument("capture", type=click.Path(path_type=Path))
@click.option("--json", "json_path", type=click.Path(path_type=Path), help="Also write the measures here.")
@click.option("--frames", "frame_list", help="Frames to measure, e.g. 0,10,20 (default: all).")
def evaluate(out: Path, capture: Path, json_path, frame_list) -> None:
    """Measure the strands in OUT against CAPTURE's ground truth (DESIGN.md, Accuracy)."""
    import json
    from .capture import load_capture
    from .evaluate import evaluate as measure
    from .io import atomic_write_text
    from .strands import load_strands
    try:
        cap = load_capture(capture)
    except CaptureError as exc:
        _fail(str(exc))
    if not (out / "strands.npz").is_file():
        _fail(f"{out / 'strands.npz'}: file is missing (run hairocl reconstruct first)")
    from .resume import made_from
    other = made_from(out, cap)
    if other is not None:
        click.echo(f"warning: {out} holds results made from {other}, not {capture}; "
                   f"measuring them anyway", err=True)
    frames = None
    if frame_list:
        try:
            frames = [int(v) for v in frame_list.split(",")]
        except ValueError:
            _fail(f"--frames '{frame_list}' is not a comma-separated list of frame indices")
        if any(not 0 <= f < cap.n_frames for f in frames):
            _fail(f"--frames {frame_list}: the capture has frames 0..{cap.n_frames - 1}")
    try:
        res = measure(load_strands(out), cap, frames, progress=True)
    except ValueError as exc:
        _fail(str(exc))
    for k, v in res.items():
        click.echo(f"{k:24s} {v:.4g}" if isinstance(v, float) else f"{k:24s} {v}")
    if json_path:
        try:
            atomic_write_text(Path(json_path), json.dumps(res, indent=1) + "\n")
        except OSError as exc:
            _fail(f"--json {json_path}: cannot write it ({exc.strerror or exc})")


if __name__ == "__main__":  # pragma: no cover
    main()
