"""Hair roots and initial growth directions (paper §4; ALGORITHM.md, Roots).

Saff-Kuijlaars directions from a centre inside the scalp; a ray along each meets the
scalp mesh (embree) at a candidate root. It is kept inside the scalp region and where
the hair mask of its most fronto-parallel camera (the one facing it most squarely) says
hair in frame 0 within roots.hair_reach of its pixel (sparse hair: strands over skin);
on a whole head, also below the scalp cap where the hull over it is as thick as over the
cap (hair grown low on the head, not hanging over bare skin). The
initial direction is the observed orientation at the root (Eq. 1-2) where there is one,
signed like the paper's heuristic and kept out of the scalp; else the heuristic about the
capture's up axis. Roots are fixed to the scalp, taken from frame 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .capture import Capture
from .config import Config, RootsConfig
from .errors import CaptureError

SKIN, HAIR = 1, 2


@dataclass
class Roots:
    """Root positions, initial directions, scalp normals, and where each came from."""

    positions: np.ndarray    # [R, 3]
    directions: np.ndarray   # [R, 3] unit
    normals: np.ndarray      # [R, 3] unit, outward
    sphere: np.ndarray       # [R, 3] the Saff-Kuijlaars direction of each root
    camera: np.ndarray       # [R] the fronto-parallel camera that said "hair"
    observed: np.ndarray     # [R] bool: the direction came from Eq. 1-2, not the heuristic

    def __len__(self) -> int:
        return len(self.positions)

    def take(self, idx) -> "Roots":
        """The roots at idx (a slice or indices), in that order."""
        return Roots(*(np.asarray(getattr(self, f))[idx] for f in
                       ("positions", "directions", "normals", "sphere", "camera", "observed")))


def saff_kuijlaars(n: int) -> np.ndarray:
    """n nearly evenly spread unit vectors (Saff & Kuijlaars 1997), z from -1 to 1."""
    if n < 1:
        return np.zeros((0, 3))
    k = np.arange(1, n + 1, dtype=np.float64)
    h = -1.0 + 2.0 * (k - 1) / max(n - 1, 1)
    theta = np.arccos(np.clip(h, -1, 1))
    phi = np.zeros(n)
    for i in range(1, n - 1):
        phi[i] = (phi[i - 1] + 3.6 / np.sqrt(n * (1 - h[i] ** 2))) % (2 * np.pi)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)


def _frame(up: np.ndarray, face: np.ndarray | None) -> np.ndarray:
    """Rotation whose third row is up (so that z along up reads the paper's heuristic)."""
    z = up / np.linalg.norm(up)
    ref = face if face is not None and abs(np.dot(face, z)) < 0.99 else \
        (np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0]))
    x = ref - np.dot(ref, z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def scalp_region(points: np.ndarray, centre: np.ndarray, up: np.ndarray,
                 face: np.ndarray | None, cfg: RootsConfig, whole_head: bool) -> np.ndarray:
    """Whether points lie where hair grows: everywhere on a scalp-only mesh; on a whole
    head, a cap about up that reaches lower behind the face (the nape) than beside it,
    less the face below the brow."""
    if not whole_head:
        return np.ones(len(points), bool)
    d = points - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    polar = np.degrees(np.arccos(np.clip(d @ up, -1, 1)))
    limit = np.full(len(points), cfg.scalp_polar_max)
    fh = None if face is None else face - np.dot(face, up) * up    # azimuth of a tilted face too
    if fh is not None and np.linalg.norm(fh) > 1e-6 and cfg.scalp_polar_back != cfg.scalp_polar_max:
        h = d - np.outer(d @ up, up)
        cos_az = (h @ fh) / np.maximum(np.linalg.norm(h, axis=1) * np.linalg.norm(fh), 1e-12)
        behind = np.clip(-cos_az, 0.0, 1.0)
        limit += (cfg.scalp_polar_back - cfg.scalp_polar_max) * behind
    return (polar <= limit) & ~on_face(points, centre, up, face, cfg)


def on_face(points: np.ndarray, centre: np.ndarray, up: np.ndarray,
            face: np.ndarray | None, cfg: RootsConfig) -> np.ndarray:
    """Whether points lie on the face: within roots.face_exclusion of the face direction,
    below the brow (none without a face direction)."""
    if face is None:
        return np.zeros(len(points), bool)
    d = points - centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    to_face = np.degrees(np.arccos(np.clip(d @ face, -1, 1)))
    below_brow = np.degrees(np.arcsin(np.clip(d @ up, -1, 1))) < cfg.brow_elevation
    return (to_face < cfg.face_exclusion) & below_brow


def hull_thickness(volume, points: np.ndarray, normals: np.ndarray, frame: int = 0
                   ) -> np.ndarray:
    """Per point on the head: how far along its outward normal the hull of `frame` reaches
    (m; 0 where the point is already outside), stepped at the voxel size."""
    step = float(volume.voxel_size)
    reach = float(np.max(np.array(volume.grid.shape) * step))
    out = np.zeros(len(points))
    going = np.arange(len(points))
    for s in np.arange(0.0, reach, step):
        going = going[volume.ld(points[going] + s * normals[going], frame) > 0]
        if len(going) == 0:
            break
        out[going] = s
    return out


def beyond_cap(volume, locs: np.ndarray, normals: np.ndarray, hair: np.ndarray,
               in_cap: np.ndarray, centre: np.ndarray, up: np.ndarray,
               face: np.ndarray | None, cfg: RootsConfig) -> np.ndarray:
    """Candidates below the whole head's cap that are scalp all the same: labelled hair, off
    the face, and under a hull as thick as the cap's median within a factor roots.beyond_cap
    either way. Short hair growing low on the head (a nape, a groom down the back) keeps the
    hull there as thick as on the crown; hanging hair over bare skin (the neck, below the
    ears) makes it far thicker, and there a hair mask cannot tell skin from scalp; skin
    that the keying took for hair has next to no hull over it."""
    cand = hair & ~in_cap & ~on_face(locs, centre, up, face, cfg)
    if not cand.any():
        return cand
    t = np.zeros(len(locs))
    pick = in_cap | cand
    t[pick] = hull_thickness(volume, locs[pick], normals[pick])
    crown = np.median(t[in_cap])
    return cand & (t <= cfg.beyond_cap * crown) & (t * cfg.beyond_cap >= crown)


CRANIUM_TOP = 0.08   # m: a whole head's centre is the sphere through its top this deep


def head_centre(mesh, up: np.ndarray) -> np.ndarray:
    """The cranium's centre on a whole head, bust or body: the least-squares sphere through
    the mesh's vertices within CRANIUM_TOP of its highest point (a bust's or a body's
    bounding sphere is centred on the chest, and a cap about it takes in face and neck)."""
    v = np.asarray(mesh.vertices, float)
    h = v @ up
    top = v[h >= h.max() - CRANIUM_TOP]
    if len(top) < 10:
        return np.asarray(mesh.bounding_sphere.primitive.center)
    A = np.concatenate([2 * top, np.ones((len(top), 1))], axis=1)
    sol, *_ = np.linalg.lstsq(A, np.sum(top * top, axis=1), rcond=None)
    c = sol[:3]
    r = np.sqrt(max(sol[3] + c @ c, 0.0))
    lo, hi = v.min(0), v.max(0)
    if not np.all(np.isfinite(c)) or r <= 0 or np.any(c < lo) or np.any(c > hi):
        return np.asarray(mesh.bounding_sphere.primitive.center)
    return c


def root_centre(capture: Capture, up: np.ndarray) -> np.ndarray:
    """Where the root rays start: the capture's scalp_centre, else a whole head's cranium
    centre, else the scalp mesh's bounding-sphere centre."""
    if capture.scalp_centre is not None:
        return np.asarray(capture.scalp_centre)
    if capture.scalp_kind == "head":
        return head_centre(capture.scalp, up)
    return np.asarray(capture.scalp.bounding_sphere.primitive.center)


FACE_MIN_SKIN = 0.01   # share of candidate roots that must show skin to infer a face direction
#                        (2% missed ruby's keyed face, 1.8%: docs/DECISIONS.md, "Roots behind ...")


def infer_face(locs: np.ndarray, centre: np.ndarray, up: np.ndarray, skin: np.ndarray
               ) -> np.ndarray | None:
    """The face direction of a whole head whose capture does not name one: the horizontal
    mean direction, from the centre, of the candidate roots above the centre's height that
    their fronto-parallel camera labels skin (the face is the head's largest bare skin)."""
    d = locs - centre
    sel = skin & ((d @ up) > -0.3 * np.linalg.norm(d, axis=1))
    if sel.sum() < max(5, FACE_MIN_SKIN * len(locs)):
        return None
    h = d[sel] - np.outer(d[sel] @ up, up)
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    f = h.mean(axis=0)
    return f / np.linalg.norm(f) if np.linalg.norm(f) > 0.2 else None


def heuristic_directions(sphere: np.ndarray, up: np.ndarray, face: np.ndarray | None) -> np.ndarray:
    """The paper's d0: -up below the equator, else the tangent with the most negative up
    component (at the exact pole, towards the back of the head)."""
    z = sphere @ up
    d = -(up[None, :] - z[:, None] * sphere)          # -up projected onto the tangent plane
    n = np.linalg.norm(d, axis=1)
    back = -face if face is not None else _frame(up, None)[0]
    back = back - np.dot(back, up) * up
    back /= np.linalg.norm(back)
    d = np.where(n[:, None] > 1e-9, d / np.maximum(n, 1e-12)[:, None], back[None, :])
    return np.where((z < 0)[:, None], -up[None, :], d)


def observed_directions(capture: Capture, volume, positions: np.ndarray, normals: np.ndarray,
                        heuristic: np.ndarray, labels: np.ndarray, config: Config | None,
                        device=None, maps=None) -> tuple[np.ndarray, np.ndarray]:
    """d0 from the observed orientation at each root where it exists: signed like the
    heuristic, projected onto the scalp's tangent plane where it would point inwards.
    Returns directions and whether each came from observation."""
    from .observe import Observer
    from .orientation import OrientationBank
    config = config or Config()
    if maps is None:
        bank = OrientationBank(config.orientation, device)
        m = bank([capture.image(j, 0) for j in range(capture.n_cameras)], labels[:, 0])
        theta, conf = m.theta[None], m.confidence[None]
    else:
        theta, conf = maps
    obs = Observer(volume, theta, conf, config.growth, device)
    o, used = obs(positions, np.zeros(len(positions), np.int32), heuristic)
    ok = used >= 2
    inward = np.sum(o * normals, axis=1) < 0
    proj = o - np.sum(o * normals, axis=1, keepdims=True) * normals
    pn = np.linalg.norm(proj, axis=1, keepdims=True)
    o = np.where((inward & ok)[:, None], proj / np.maximum(pn, 1e-12), o)
    ok &= ~(inward & (pn[:, 0] < 1e-6))
    return np.where(ok[:, None], o, heuristic), ok


def roots(capture: Capture, volume=None, labels: np.ndarray | None = None,
          config: Config | None = None, device=None, maps=None) -> Roots:
    """Roots on the scalp where frame 0's hair masks say hair (see module docstring).

    With a ``volume``, initial directions come from the observed orientation at the root
    (frame 0's orientation maps, computed on ``device`` unless ``maps`` = (theta,
    confidence) [1, C, H, W] is given); without one, from the paper's heuristic.
    """
    from .segment import hair_reach, segment
    from .volume import reach_pixels
    cfg = (config or Config()).roots
    if labels is None:
        labels = segment(capture, config)
    mesh = capture.scalp
    up = capture.up / np.linalg.norm(capture.up)
    whole_head = capture.scalp_kind == "head"
    centre = root_centre(capture, up)
    R = _frame(up, capture.face)
    sphere = saff_kuijlaars(cfg.count) @ R          # z of the construction along up
    origins = np.broadcast_to(centre, sphere.shape)
    locs, ray_idx, tri = mesh.ray.intersects_location(np.ascontiguousarray(origins),
                                                      np.ascontiguousarray(sphere),
                                                      multiple_hits=False)
    if len(ray_idx) == 0:
        raise CaptureError(capture.scalp_path, "no ray from the scalp centre meets the scalp "
                                               "mesh: set scalp_centre in capture.toml")
    order = np.argsort(ray_idx)
    locs, ray_idx, tri = locs[order], ray_idx[order], tri[order]
    normals = mesh.face_normals[tri]
    flip = np.sum(normals * (locs - centre), axis=1) < 0
    normals[flip] *= -1
    cam_of = np.full(len(locs), -1)
    best = np.full(len(locs), -np.inf)
    for j, c in enumerate(capture.cameras):
        uv, z = c.project(locs, return_depth=True)
        view = c.center - locs
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        facing = np.sum(view * normals, axis=1)
        ok = (z > 0) & c.in_image(uv) & (facing > 0) & (facing > best)
        best = np.where(ok, facing, best)
        cam_of = np.where(ok, j, cam_of)
    label = np.full(len(locs), 255, np.uint8)      # frame 0's label at each candidate
    hair = np.zeros(len(locs), bool)               # hair there, within roots.hair_reach
    grown = labels[:, :1]
    if volume is not None and cfg.hair_reach > 0:
        grown = hair_reach(grown, reach_pixels(volume, cfg.hair_reach))
    for j in np.unique(cam_of[cam_of >= 0]):
        sel = cam_of == j
        c = capture.cameras[j]
        px = np.rint(c.project(locs[sel])).astype(np.int64)
        px[:, 0] = np.clip(px[:, 0], 0, c.width - 1)
        px[:, 1] = np.clip(px[:, 1], 0, c.height - 1)
        label[sel] = labels[j, 0][px[:, 1], px[:, 0]]
        hair[sel] = grown[j, 0][px[:, 1], px[:, 0]] == HAIR
    face = capture.face
    if whole_head and face is None:             # the face: where skin is, no reach
        face = infer_face(locs, centre, up, label == SKIN)
    keep = scalp_region(locs, centre, up, face, cfg, whole_head)
    keep &= hair | ((cam_of < 0) & cfg.unfaced)
    if whole_head and volume is not None and cfg.beyond_cap > 0 and keep.any():
        keep |= beyond_cap(volume, locs, normals, hair, keep, centre, up, face, cfg)
    sp = sphere[ray_idx][keep]
    pos, nrm = locs[keep], normals[keep]
    dirs = heuristic_directions(sp, up, face)
    observed = np.zeros(len(pos), bool)
    if cfg.initial not in ("observed", "heuristic"):
        raise ValueError(f"roots.initial = '{cfg.initial}': expected 'observed' or 'heuristic'")
    if volume is not None and len(pos) and cfg.initial == "observed":
        dirs, observed = observed_directions(capture, volume, pos, nrm, dirs, labels, config,
                                             device, maps)
    return Roots(pos, dirs, nrm, sp, cam_of[keep], observed)
