"""Synthetic captures with ground truth: a groom on a head, in a fan's wind, filmed by a rig.

``make_capture(out, preset="small", ...)`` writes a folder in the capture contract
(capture.toml, cameras.json, images/, masks/, scalp.obj, groundtruth/strands.npz). The
same arguments give the same bytes: every random draw comes from the seed, images are
rendered independently per (camera, frame), and archives carry fixed timestamps.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..cameras import write_cameras_json
from ..io import atomic_write_bytes, atomic_write_text, save_npz, write_png
from .groom import STYLES, Groom, animate_frame, make_groom
from .head import EllipsoidHead, MeshHead, write_obj
from .looks import LOOKS, hair_colours, look_named
from .placed import place_groom, to_groom
from .render import head_view, light_transmittance, render_view
from .rig import RIGS, paper_rig, ring_rig

__all__ = ["SynthSpec", "PRESETS", "STYLES", "RIGS", "LOOKS", "make_capture", "with_true_masks",
           "EllipsoidHead", "MeshHead"]


@dataclass(frozen=True)
class SynthSpec:
    """Everything that determines a synthetic capture."""

    hairs: int = 3000               # small preset: 300 strands left most of a 240x180 view's
    frames: int = 4                 # hair region bare, unlike any real head of hair
    style: str = "straight"
    rig: str = "paper"
    cameras: int = 5
    width: int = 240
    height: int = 180
    length: float = 0.14            # m, mean strand length
    segment: float = 2e-3           # m, ground-truth point spacing
    strand_width_px: float = 1.5    # rendered strand width (a wisp of a few hairs)
    fps: float = 30.0
    wind_strength: float = 0.45     # rad at the tip
    strand_phase: float = 0.3       # each strand's gust phase offset, x its U(0, 2 pi) phase:
                                    # 0.3 puts neighbours 1 mm apart up to 1.9 rad apart, so they
                                    # move nearly independently; 0 is one coherent wave
    seed: int = 0
    look: str = "classic"           # hairocl.synth.looks: classic (the presets' own) or photographic
    groom: tuple = ()               # groom files made elsewhere (replace the generated groom)
    units: str = "m"                # the groom's and head's units: m, cm, mm or metres per unit
    up: str = "+z"                  # the groom's up axis and face direction
    face: str = "-y"
    follow: int = 0                 # follow hairs per guide strand of a groom file
    withhold_masks: bool = False    # true masks go to groundtruth/masks/, not masks/


PRESETS = {
    "small": SynthSpec(),
    "paper": SynthSpec(hairs=5000, frames=30, cameras=12, width=640, height=480,
                       length=0.16),
}


def _light(head: EllipsoidHead) -> np.ndarray:
    v = np.array([-0.5, -0.4, 0.75])
    return v / np.linalg.norm(v)


def build_rig(spec: SynthSpec, head: EllipsoidHead, points: np.ndarray | None = None):
    """The cameras of a spec, aimed a little below the head centre (where hair hangs); or,
    given the hair's points, at their box centre with lenses wide enough to frame them."""
    focal = None
    if points is None:
        target = head.centre - head.up * 0.04
    else:
        lo, hi = points.min(0), points.max(0)
        target = (lo + hi) / 2
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        distance = 0.85 if spec.rig == "paper" else 1.0
        focal = min(1100.0 * spec.width / 640.0,
                    0.5 * min(spec.width, spec.height) * distance / max(radius, 1e-3))
    if spec.rig == "paper":
        side = np.array([-1.0, 0.0, 0.0])  # the subject's right side (face is -y)
        return paper_rig(target, side, head.up, spec.cameras, spec.width, spec.height,
                         focal=focal)
    if spec.rig == "ring":
        return ring_rig(target, head.up, spec.cameras, spec.width, spec.height, focal=focal)
    raise ValueError(f"rig '{spec.rig}' is not one of {', '.join(RIGS)}")


# worker state, inherited through fork
_JOB: dict = {}


def _animate_job(k: int) -> np.ndarray:
    spec = _JOB["spec"]
    return animate_frame(_JOB["groom"], _JOB["head"], k, spec.fps, _JOB["wind"],
                         spec.wind_strength, strand_phase=spec.strand_phase)


def _head_job(j: int):
    look = _JOB["look"]
    return head_view(_JOB["cams"][j], _JOB["head"], _JOB["light"],
                     look if look.photographic else None)


def _shadow_job(k: int) -> np.ndarray:
    look = _JOB["look"]
    return light_transmittance(_JOB["pos"][:, k], look.light_dir,
                               look.width_um * 1e-6 * max(1, look.fibres),
                               look.shadow).astype(np.float32)


def _render_job(args: tuple[int, int]) -> tuple[int, int]:
    j, k = args
    cams, hvs, pos, groom, light, spec, out, look = (
        _JOB[n] for n in ("cams", "hvs", "pos", "groom", "light", "spec", "out", "look"))
    rng = np.random.default_rng([spec.seed, 7919, j, k])
    shadow = _JOB["shadow"][k] if look.photographic else None
    img, labels = render_view(cams[j], hvs[j], pos[:, k], groom.colours, light,
                              spec.strand_width_px, rng, look=look, shadow=shadow)
    name = cams[j].name
    write_png(out / "images" / name / f"{k:06d}.png", img)
    masks = out / ("groundtruth/masks" if spec.withhold_masks else "masks")
    write_png(masks / name / f"{k:06d}.png", labels)
    return j, k


def _capture_toml(spec: SynthSpec, head: EllipsoidHead, preset: str) -> str:
    fields = "\n".join(f"# {k} = {v!r}" for k, v in asdict(spec).items())
    if spec.groom:  # as a user's capture of a real head would say: only the mesh and up
        name = "-".join(Path(str(g)).stem for g in spec.groom[:1])
        head_keys = "# the scalp mesh is the whole head; the capture does not say so\n"
        return (f'name = "synth-groom-{name}-{spec.look}-s{spec.seed}"\n'
                f'units = "m"\nup = "+z"\nfps = {spec.fps!r}\nframes = {spec.frames}\n'
                f'scalp = "scalp.obj"\n{head_keys}cameras = "cameras.json"\n\n'
                f'# made by hairocl.synth with:\n{fields}\n')
    return (f'name = "synth-{preset}-{spec.style}-{spec.rig}-s{spec.seed}"\n'
            f'units = "m"\nup = "+z"\nfps = {spec.fps!r}\nframes = {spec.frames}\n'
            f'scalp = "scalp.obj"\nscalp_kind = "head"\n'
            f'face = [{", ".join(repr(float(x)) for x in head.face)}]\n'
            f'scalp_centre = [{", ".join(repr(float(x)) for x in head.centre)}]\n'
            f'cameras = "cameras.json"\n\n# made by hairocl.synth with:\n{fields}\n')


class WorkerDied(RuntimeError):
    """A synth worker process was killed (most often by the system, for memory)."""


def make_capture(out: str | Path, preset: str = "small", progress: bool = True,
                 workers: int | None = None, head_mesh=None, **overrides) -> Path:
    """Write a synthetic capture to ``out`` and return its path.

    ``overrides`` replace fields of the preset's :class:`SynthSpec` (hairs, frames,
    style, rig, cameras, width, height, seed, look, …). ``head_mesh`` (a path or a
    trimesh, metres, +z up, face towards -y) replaces the ellipsoid head. ``groom`` (a
    list of files, :mod:`hairocl.synth.readers`) replaces the generated groom; its head
    mesh, in the groom's own units and axes (``units``, ``up``, ``face``), is
    ``head_mesh``; without one an ellipsoid is fitted to its roots.
    """
    if preset not in PRESETS:
        raise ValueError(f"preset '{preset}' is not one of {', '.join(PRESETS)}")
    if overrides.get("groom"):
        overrides["groom"] = tuple(str(g) for g in overrides["groom"])
    spec = replace(PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None})
    look = look_named(spec.look)
    if spec.style not in STYLES:
        raise ValueError(f"style '{spec.style}' is not one of {', '.join(STYLES)}")
    if spec.hairs < 1 or spec.frames < 1 or spec.cameras < 1:
        raise ValueError("hairs, frames and cameras must be at least 1")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    if spec.groom:
        placed = place_groom(list(spec.groom), head_mesh, spec.units, spec.up, spec.face,
                             spec.follow, spec.segment, spec.seed)
        head = placed.head
        groom: Groom = to_groom(placed, hair_colours(look, len(placed.strands), rng), rng,
                                spec.segment)
        pts = np.concatenate(placed.strands)
        cams = build_rig(spec, head, pts)
    else:
        head = EllipsoidHead() if head_mesh is None else MeshHead(head_mesh)
        cams = build_rig(spec, head)
        groom = make_groom(head, spec.hairs, spec.style, spec.length, spec.segment, rng)
        if look.photographic:
            groom.colours = hair_colours(look, len(groom.roots), rng)
    wind = np.array([0.0, 1.0, 0.15])
    wind /= np.linalg.norm(wind)
    light = look.light_dir if look.photographic else _light(head)
    _JOB.update(cams=cams, groom=groom, head=head, light=light, spec=spec, out=out, wind=wind,
                look=look)
    jobs = [(j, k) for k in range(spec.frames) for j in range(len(cams))]
    n_workers = workers or min(len(jobs), os.cpu_count() or 1)
    forks = n_workers > 1 and "fork" in mp.get_all_start_methods()
    pool = _pool(n_workers) if forks else None
    run = pool.map if pool else map
    bar = None
    try:
        frames = list(run(_animate_job, range(spec.frames)))
        pos = np.stack(frames, axis=1).astype(np.float32)  # [S, F, P, 3]; 0.1 µm at 2 m
        hvs = list(run(_head_job, range(len(cams))))
        write_cameras_json(cams, out / "cameras.json")
        mesh = head.mesh()
        atomic_write_bytes(out / "scalp.obj", write_obj(None, mesh.vertices, mesh.faces))
        save_npz(out / "groundtruth" / "strands.npz", positions=pos,
                 point_count=groom.point_count.astype(np.int32), roots=groom.roots,
                 root_normals=head.normal(groom.roots), colours=groom.colours,
                 segment_length=np.float64(spec.segment), fps=np.float64(spec.fps))
        if pool:  # the workers were forked before these existed: start fresh ones
            pool.shutdown()
        _JOB.update(hvs=hvs, pos=pos)
        if look.photographic:  # a second or two a frame; the render workers fork after it
            _JOB["shadow"] = [_shadow_job(k) for k in range(spec.frames)]
        pool = _pool(n_workers) if forks else None
        if progress:
            from ..progress import bar as progress_bar
            bar = progress_bar(total=len(jobs), desc="synth: render", unit="img")
        done = (as_completed([pool.submit(_render_job, job) for job in jobs]) if pool
                else (_render_job(job) for job in jobs))
        for f in done:
            if pool:
                f.result()
            if bar:
                bar.update()
        # the manifest last: a render cut off leaves a folder no loader takes for a capture
        atomic_write_text(out / "capture.toml", _capture_toml(spec, head, preset))
    except BrokenProcessPool:
        raise WorkerDied(
            f"{out}: a synth worker process died (killed by the system, most often for "
            f"memory: {len(cams)} views of {spec.width}x{spec.height}, {n_workers} at a "
            f"time); the folder is left without capture.toml. Rerun with fewer workers "
            f"(hairocl synth --workers 1), views or pixels") from None
    finally:
        if bar:
            bar.close()
        if pool:
            pool.shutdown(cancel_futures=True)
        _JOB.clear()
    return out


def _pool(n: int) -> ProcessPoolExecutor:
    """Forked workers that see _JOB as it is now; one that dies raises BrokenProcessPool in
    the parent instead of leaving its task, and the render, waiting forever."""
    return ProcessPoolExecutor(n, mp_context=mp.get_context("fork"))


def with_true_masks(path: str | Path) -> Path:
    """For a capture made with ``withhold_masks``: a sibling capture folder (``<name>-masks``)
    that gives its true masks, linking to the same images and ground truth. Evaluation
    needs it (recall counts the hair the true masks show), and so does a run with the
    masks given beside the keying run."""
    path = Path(path)
    given = path.with_name(path.name + "-masks")
    if (given / "capture.toml").is_file():
        return given
    if not (path / "groundtruth" / "masks").is_dir():
        raise ValueError(f"{path}: no groundtruth/masks/ (made without withhold_masks?)")
    given.mkdir(exist_ok=True)
    for name in sorted(os.listdir(path)):
        dst = given / name
        if name not in ("masks", "contact_sheet.png") and not dst.exists():
            os.symlink((path / name).resolve(), dst)
    if not (given / "masks").exists():
        os.symlink((path / "groundtruth" / "masks").resolve(), given / "masks")
    return given
