"""The hidden-surface processor: a Whitted ray tracer that emits point samples (P&C 1981, §3.1).

``Tracer(frame).trace()`` traces pin-hole rays through the pixel corners of the frame (plus an
overscan margin), subdivides busy pixels adaptively (:mod:`cinelens.trace.sampler`) and returns a
:class:`~cinelens.samples.SampleBuffer`: film position, scene-linear RGB, axial depth, surface id
and the motion vector of every sample.

Everything is batched: each pass of the sampler traces all its rays as tensors. The stages are
modules of their own: the scene's device tables (:mod:`cinelens.trace.compile`), intersection
(:mod:`cinelens.trace.intersect`), Whitted shading (:mod:`cinelens.trace.shade`) and motion over
the shutter (:mod:`cinelens.trace.motion`); this module traces points with them and assembles
the sample buffer and the pin-hole image.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt

from cinelens.budget import check_extent, check_memory, format_number
from cinelens.errors import OptionError
from cinelens.samples.buffer import SampleBuffer
from cinelens.scene.types import Frame
from cinelens.threads import torch_threads
from cinelens.trace.compile import compile_scene
from cinelens.trace.intersect import Hits, intersect
from cinelens.trace.motion import motion_vectors
from cinelens.trace.sampler import AdaptiveResult, adaptive_sample, pixel_image
from cinelens.trace.settings import TraceSettings
from cinelens.trace.shade import shade

#: Memory per point kept for the hidden pass (the first hit: direction, point, normal, distance, primitive).
FIRST_HIT_BYTES_PER_POINT: int = 48
#: Memory per point and hidden layer (its sample fields, kept or not, before the buffer is assembled).
LAYER_BYTES_PER_POINT: int = 40

#: Analytic shapes that enclose a volume (the cylinder and cone are capped).
CLOSED_SHAPES: frozenset[str] = frozenset({"sphere", "cube", "cylinder", "cone", "capsule"})

#: Exits of closed objects a continued ray passes through per hidden layer before it gives up.
MAX_EXITS: int = 4

#: Film distance (px) added to the silhouette band in which hidden surfaces are kept: the pin-hole
#: silhouettes are found on the pixel-corner lattice (half a pixel off at worst), and the splat of a
#: sample reaches half a pixel (its footprint) past its CoC.
EDGE_SLACK_PX: float = 2.0
#: Neighbouring pixel corners of one surface whose depths differ by more than this fraction are a
#: silhouette (a surface that occludes itself).
EDGE_DEPTH_JUMP: float = 0.05

#: Memory per point of the tracer's first pass (the ray, hit, shading and sample tensors of one lattice
#: point), bytes: the estimate :func:`check_trace` holds against the memory budget.
TRACE_BYTES_PER_POINT: int = 256


def check_trace(width_px: int, height_px: int, margin_px: int, layers: int = 1) -> None:
    """Raise :class:`~cinelens.budget.BudgetError` before tracing a raster (plus its overscan margin) whose
    first pass alone (one point per pixel corner) would be over the extent cap or the memory budget;
    adaptive refinement adds points only where pixels are split. With ``layers > 1`` each point also
    keeps its first hit and its hidden surfaces' fields (:data:`LAYER_BYTES_PER_POINT`)."""
    w, h = int(width_px) + 2 * int(margin_px), int(height_px) + 2 * int(margin_px)
    where = f"resolution {width_px}x{height_px}" + (
        f" with {format_number(margin_px)} px overscan" if margin_px else ""
    )
    check_extent(where, "the traced raster", max(w, h))
    points = (w + 1) * (h + 1)
    per_point = TRACE_BYTES_PER_POINT
    if layers > 1:
        per_point += FIRST_HIT_BYTES_PER_POINT + LAYER_BYTES_PER_POINT * (layers - 1)
    check_memory(where, f"the tracer's first pass ({format_number(points)} points)", per_point * points)


@dataclass
class TraceResult:
    """What :meth:`Tracer.run` returns: the samples and the pin-hole image with its AOVs.

    Attributes
    ----------
    samples : SampleBuffer
    rgb : torch.Tensor, (H, W, 3) — the pin-hole image (P&C 1981, Fig. 10), scene-linear.
    depth, surface_id, motion : torch.Tensor, (H, W), (H, W), (H, W, 2) — AOVs from the sample nearest
        each pixel centre (the centre sample where the pixel was split, else its top-left corner).
    counts : list[int] — samples traced per subdivision level.
    seconds : float — wall time of the trace.
    """

    samples: SampleBuffer
    rgb: torch.Tensor
    depth: torch.Tensor
    surface_id: torch.Tensor
    motion: torch.Tensor
    counts: list[int] = field(default_factory=list)
    seconds: float = 0.0


class Tracer:
    """Trace one :class:`~cinelens.scene.types.Frame` into point samples.

    Parameters
    ----------
    frame : Frame
        Camera (and camera at shutter open / close) and scene.
    settings : TraceSettings, optional
    **overrides
        Fields of :class:`TraceSettings` to change, e.g. ``Tracer(frame, overscan_px=12)``.
    """

    def __init__(self, frame: Frame, settings: TraceSettings | None = None, **overrides: Any):
        settings = settings or TraceSettings()
        names = {f.name for f in fields(TraceSettings)}
        for k in overrides:
            if k not in names:
                raise OptionError(k, overrides[k], "a TraceSettings field: " + ", ".join(sorted(names)))
        self.settings = replace(settings, **overrides)
        self.frame = frame
        self.camera = frame.camera
        dev = self.settings.device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.device = torch.device(dev)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise OptionError("device", dev, "cpu (no CUDA device is available)")
        self.scene = compile_scene(frame, self.settings, self.device)
        fb = self.camera.filmback
        self.pixel_angle = fb.pixel_pitch_mm / self.camera.lens.focal_length_mm
        far = float(self.camera.clipping_range_mm[1])
        self.miss_depth = float(self.settings.miss_depth_mm or min(far, 1e7))

    def intersect(self, o: torch.Tensor, d: torch.Tensor) -> Hits:
        """Nearest hits of world rays ``o + t d`` (``d`` unit), (N, 3) each, against every primitive."""
        return intersect(self.scene, o, d)

    def trace_points(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        """Trace pin-hole rays through raster positions (N,) px; per-sample fields (not yet a buffer)."""
        outs: list[dict[str, torch.Tensor]] = []
        cs = self.settings.chunk_rays
        for s in range(0, x_px.shape[0], cs):
            outs.append(self._trace_chunk(x_px[s : s + cs], y_px[s : s + cs]))
        if not outs:
            return self._trace_chunk(x_px, y_px)
        return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}

    def _trace_chunk(self, x_px: torch.Tensor, y_px: torch.Tensor) -> dict[str, torch.Tensor]:
        cam = self.camera
        x64 = x_px.to(self.device, torch.float64)
        y64 = y_px.to(self.device, torch.float64)
        o, d = cam.pinhole_rays(x64, y64)
        o, d = o.to(torch.float32).contiguous(), d.to(torch.float32).contiguous()
        rgb, hits = shade(self.scene, self.settings, o, d, self.pixel_angle)
        miss = hits.prim < 0
        _, _, depth = cam.project(hits.p.to(torch.float64))
        depth = torch.where(miss, torch.full_like(depth, self.miss_depth), depth).to(torch.float32)
        sid = torch.where(
            miss,
            torch.full_like(hits.prim, -1),
            self.scene.surface_ids[hits.prim.clamp_min(0)].to(torch.int64),
        ).to(torch.int32)
        motion, d_open, d_close = motion_vectors(self.scene, self.frame, hits, o, d, depth, self.miss_depth)
        out = {
            "rgb": rgb,
            "alpha": (~miss).to(torch.float32),  # a ray that hits nothing sees transparent film
            "depth": depth,
            "surface_id": sid,
            "motion": motion,
            "depth_open": d_open,
            "depth_close": d_close,
        }
        if self.settings.layers > 1:  # what continuing the ray past its first hit needs
            out.update(
                {
                    "first.d": d,
                    "first.p": hits.p,
                    "first.ng": hits.ng,
                    "first.t": hits.t,
                    "first.prim": hits.prim,
                }
            )
        return out

    def coc_px(self, depth_mm: torch.Tensor) -> torch.Tensor:
        """CoC radius (px, float64) of depths (mm) at the frame's lens, on the frame's raster: the radius
        the focus processor blurs them by (on the paper film the frame is magnified by ``V_U / F``)."""
        lens, fb, film = self.camera.lens, self.camera.filmback, self.settings.film
        z = depth_mm.to(torch.float64)
        if lens.is_pinhole:
            return torch.zeros_like(z)
        c = lens.coc_radius_px(z.clamp_min(lens.focal_length_mm * 1.0001), fb, film)
        return torch.as_tensor(c, dtype=torch.float64, device=z.device).abs() * lens.film_magnification(film)

    def _next_surfaces(
        self, o: torch.Tensor, d: torch.Tensor, travelled: torch.Tensor, entered: list[torch.Tensor]
    ) -> tuple[Hits, torch.Tensor, torch.Tensor]:
        """The next surface along rays continued from ``o`` (just past a hit), skipping exits.

        A back-facing hit on a primitive the ray entered earlier (a front-facing hit in ``entered``,
        one (N,) prim tensor per surface so far) is the far side of a closed object: no lens point sees
        it, so the ray goes on through it (up to :data:`MAX_EXITS` times). Returns the hits, the ray
        origins they are relative to, and the distance from the eye to those origins, mm, (N,) each.
        """
        eps = self.settings.ray_epsilon_mm
        n = o.shape[0]
        pending = torch.arange(n, device=o.device)
        done_i: list[torch.Tensor] = []
        done_h: list[Hits] = []
        done_o: list[torch.Tensor] = []
        done_t: list[torch.Tensor] = []
        cur_o, cur_t = o, travelled
        for attempt in range(MAX_EXITS + 1):
            h = intersect(self.scene, cur_o, d[pending])
            back = (h.prim >= 0) & ((d[pending] * h.ng).sum(-1) > 0)
            inside = torch.zeros_like(back)
            for e in entered:
                inside |= e[pending] == h.prim
            skip = back & inside
            if attempt == MAX_EXITS:
                h.prim = torch.where(skip, torch.full_like(h.prim, -1), h.prim)
                skip = torch.zeros_like(skip)
            keep = ~skip
            done_i.append(pending[keep])
            done_h.append(Hits(*(getattr(h, f.name)[keep] for f in fields(Hits))))
            done_o.append(cur_o[keep])
            done_t.append(cur_t[keep])
            if not bool(skip.any()):
                break
            cur_o = h.p[skip] + eps * d[pending[skip]]
            cur_t = cur_t[skip] + h.t[skip] + eps
            pending = pending[skip]
        idx = torch.cat(done_i)
        order = torch.empty_like(idx)
        order[idx] = torch.arange(idx.numel(), device=idx.device)
        hits = Hits(*(torch.cat([getattr(x, f.name) for x in done_h])[order] for f in fields(Hits)))
        return hits, torch.cat(done_o)[order], torch.cat(done_t)[order]

    def hidden_points(self, first: dict[str, torch.Tensor], edge_px: torch.Tensor) -> dict[str, torch.Tensor]:
        """The hidden surfaces behind first hits: ``first`` holds the primary rays' directions and hits
        (``first.d``, ``first.p``, ``first.ng``, ``first.t``, ``first.prim``, N first, as
        :meth:`trace_points` returns them with ``layers > 1``) and ``depth``; ``edge_px`` (N,) their
        film distance to the nearest silhouette of the pin-hole image, px. Returns per-ray
        ``h<k>.<field>`` tensors (see :meth:`_hidden`)."""
        outs: list[dict[str, torch.Tensor]] = []
        cs = self.settings.chunk_rays
        n = int(edge_px.shape[0])
        for s in range(0, max(n, 1), cs):  # one (empty) chunk for no rays
            f = {k: t[s : s + cs].to(self.device) for k, t in first.items()}
            m = f["first.t"].shape[0]
            z3 = torch.zeros(m, 3, device=self.device)
            z2 = torch.zeros(m, 2, device=self.device)
            hits = Hits(
                f["first.t"],
                f["first.prim"],
                f["first.p"],
                f["first.ng"],
                f["first.ng"],
                z2,
                z3,
                z3,
                torch.full_like(f["first.prim"], -1),
                z2,
            )
            d = f["first.d"]
            outs.append(self._hidden(d, hits, f["depth"], edge_px[s : s + cs].to(self.device)))
        return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}

    def _hidden(
        self, d: torch.Tensor, hits: Hits, depth: torch.Tensor, edge_px: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The surfaces behind each primary ray's first hit (``d`` (N, 3) unit directions, ``hits`` and
        ``depth`` (N,) mm its first hits) that a lens could uncover.

        The ray is continued from just past each hit (``ray_epsilon_mm`` along it) up to
        ``layers - 1`` surfaces. The k-th surface behind the first hit is kept (``h<k>.ok``) where
        (a) the largest CoC radius of it and the nearer surfaces of its ray is at least
        ``layer_coc_px``, and (b) the ray's film point is within ``c_n + c_k +`` :data:`EDGE_SLACK_PX` of
        a silhouette of the pin-hole image (``edge_px``), ``c_n`` the largest CoC of the nearer surfaces
        and ``c_k`` the surface's own: the nearer surface's blur uncovers what is behind it up to ``c_n``
        inside its silhouette, and the hidden surface's light spreads ``c_k`` on the film, so farther
        in it reaches no film point the nearer one leaves open (equivalently: a lens point sees the two
        depths displaced by the difference of their signed eq. (8) blurs, at most ``c_n + c_k``). Kept
        surfaces are shaded like first hits (same lights, shadow rays and bounces). Returns per-ray
        tensors ``h<k>.<field>`` for k = 1 .. layers - 1 (zeros where not kept).
        """
        st = self.settings
        n = d.shape[0]
        dev = d.device
        eps = st.ray_epsilon_mm
        edge_px = edge_px.to(torch.float64)
        miss = hits.prim < 0
        reach = torch.where(miss, torch.zeros_like(depth, dtype=torch.float64), self.coc_px(depth))
        alive = ~miss
        pos, t_eye = hits.p, torch.nan_to_num(hits.t, posinf=0.0)
        entered = [
            torch.where(alive & ((d * hits.ng).sum(-1) < 0), hits.prim, torch.full_like(hits.prim, -1))
        ]
        out: dict[str, torch.Tensor] = {}
        for k in range(1, st.layers):
            f = {
                "ok": torch.zeros(n, dtype=torch.bool, device=dev),
                "rgb": torch.zeros(n, 3, device=dev),
                "depth": torch.zeros(n, device=dev),
                "surface_id": torch.full((n,), -1, dtype=torch.int32, device=dev),
                "motion": torch.zeros(n, 2, device=dev),
                "depth_open": torch.zeros(n, device=dev),
                "depth_close": torch.zeros(n, device=dev),
            }
            idx = torch.nonzero(alive).flatten()
            if idx.numel():
                dd = d[idx]
                h, ho, ht = self._next_surfaces(
                    pos[idx] + eps * dd, dd, t_eye[idx] + eps, [e[idx] for e in entered]
                )
                hit = h.prim >= 0
                _, _, z = self.camera.project(h.p.to(torch.float64))
                z = torch.where(hit, z, torch.zeros_like(z))
                ck = torch.where(hit, self.coc_px(z), torch.zeros_like(z))
                r = torch.maximum(reach[idx], ck)
                keep = hit & (r >= st.layer_coc_px) & (edge_px[idx] <= reach[idx] + ck + EDGE_SLACK_PX)
                # the next layer continues behind every surface found (kept or not)
                alive = torch.zeros_like(alive)
                alive[idx[hit]] = True
                reach[idx] = r
                pos = pos.clone()
                pos[idx[hit]] = h.p[hit]
                t_eye = t_eye.clone()
                t_eye[idx[hit]] = ht[hit] + h.t[hit]
                front = hit & ((dd * h.ng).sum(-1) < 0)
                e = torch.full_like(hits.prim, -1)
                e[idx[front]] = h.prim[front]
                entered.append(e)
                ks = torch.nonzero(keep).flatten()
                if ks.numel():
                    hk = Hits(*(getattr(h, fl.name)[ks] for fl in fields(Hits)))
                    rgb, _ = shade(self.scene, st, ho[ks], dd[ks], self.pixel_angle, first=hk, path0=ht[ks])
                    zk = z[ks].to(torch.float32)
                    mot, zo, zc = motion_vectors(
                        self.scene, self.frame, hk, ho[ks], dd[ks], zk, self.miss_depth
                    )
                    g = idx[ks]
                    f["ok"][g] = True
                    f["rgb"][g] = rgb
                    f["depth"][g] = zk
                    f["surface_id"][g] = self.scene.surface_ids[hk.prim].to(torch.int32)
                    f["motion"][g] = mot
                    f["depth_open"][g] = zo
                    f["depth_close"][g] = zc
            out.update({f"h{k}.{name}": v for name, v in f.items()})
        return out

    def run(self) -> TraceResult:
        """Trace the frame: samples plus the pin-hole image and its AOVs."""
        with torch_threads(self.settings.threads, self.device):
            return self._run()

    def _run(self) -> TraceResult:
        t0 = time.perf_counter()
        fb = self.camera.filmback
        W, H = fb.width_px, fb.height_px
        margin = int(math.ceil(self.settings.overscan_px - 1e-9))
        check_trace(W, H, margin, self.settings.layers)
        res: AdaptiveResult = adaptive_sample(
            W, H, margin, self.settings.aa_levels, self.settings.aa_threshold, self.trace_points, self.device
        )
        v = res.values
        if self.settings.layers > 1:
            v = {**v, **self._hidden_pass(res, v)}
        img = pixel_image(res, v["rgb"], W, H)
        S = res.scale
        # AOVs: the centre sample of a split pixel, else the pixel's top-left corner.
        jy, jx = torch.meshgrid(
            torch.arange(H, device=self.device), torch.arange(W, device=self.device), indexing="ij"
        )
        X = (jx.flatten() + margin) * S
        Y = (jy.flatten() + margin) * S
        ic = res.lookup(X + S // 2, Y + S // 2) if S > 1 else torch.full_like(X, -1)
        it = res.lookup(X, Y)
        idx = torch.where(ic >= 0, ic, it)
        depth_img = v["depth"][idx].reshape(H, W)
        sid_img = v["surface_id"][idx].reshape(H, W)
        mot_img = v["motion"][idx].reshape(H, W, 2)
        # Pixel-major order (the deep file's order): pixel of floor(x), floor(y), then lattice order.
        fxy = res.film_xy()
        kx = torch.remainder(res.keys, res.stride)
        ky = torch.div(res.keys, res.stride, rounding_mode="floor")
        Wt = W + 2 * margin + 1
        pix = torch.div(ky, S, rounding_mode="floor") * Wt + torch.div(kx, S, rounding_mode="floor")
        sub = torch.remainder(ky, S) * S + torch.remainder(kx, S)
        order = torch.argsort(pix * S * S + sub)
        weight = res.weights()
        cols = {
            "film_xy": fxy,
            "rgb": v["rgb"],
            "depth": v["depth"],
            "surface_id": v["surface_id"],
            "motion": v["motion"],
            "depth_open": v["depth_open"],
            "depth_close": v["depth_close"],
            "weight": weight,
            "alpha": v["alpha"],
            "footprint": res.footprints(),
        }
        extra: dict[str, Any] = {}
        if self.settings.layers > 1:
            cols, order, hidden = self._layered(cols, v, pix * S * S + sub)
            extra = {"layers": self.settings.layers, "hidden_samples": hidden}
        samples = SampleBuffer(
            **{name: t[order] for name, t in cols.items()},
            width_px=W,
            height_px=H,
            overscan_px=float(margin),
            shutter=(float(self.camera.shutter.open), float(self.camera.shutter.close)),
            id_to_path=dict(self.frame.scene.id_to_path) or {p.surface_id: p.path for p in self.scene.prims},
            metadata=self.metadata(),
        )
        secs = time.perf_counter() - t0
        samples.metadata["trace_seconds"] = round(secs, 3)
        samples.metadata["samples_per_level"] = list(res.counts)
        samples.metadata.update(extra)
        return TraceResult(samples, img, depth_img, sid_img, mot_img, list(res.counts), secs)

    def _hidden_pass(self, res: AdaptiveResult, v: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Hidden surfaces behind the traced lattice points (``h<k>.<field>``, N first, see :meth:`_hidden`).

        Only rays that could keep one are continued: a first hit whose CoC ``c_1``, or the largest CoC
        behind it ``c_b = max(c_1, c(z_max))`` (eq. (8) grows monotonically away from the focus; ``z_max``
        the farthest first hit of the frame: a surface behind everything the pin-hole sees is taken to
        be no farther), reaches ``layer_coc_px``, within ``c_1 + c_b +`` :data:`EDGE_SLACK_PX` of a
        pin-hole silhouette; and not a first hit leaving a closed shape (:data:`CLOSED_SHAPES`: the
        camera is inside it, as in the paper's background sphere).
        """
        n = res.keys.numel()
        dev = res.keys.device
        hit = v["surface_id"] >= 0
        c1 = torch.where(hit, self.coc_px(v["depth"]), torch.zeros(n, dtype=torch.float64, device=dev))
        zmax = v["depth"][hit].max() if bool(hit.any()) else torch.tensor(self.miss_depth)
        far = float(self.coc_px(zmax.reshape(1).to(torch.float64))[0])
        cb = c1.clamp_min(far)
        cand = hit & (cb >= self.settings.layer_coc_px)
        # a back-facing first hit on a closed shape: the camera is inside it, nothing behind can be seen
        closed = torch.zeros(len(self.scene.prims) + 1, dtype=torch.bool, device=dev)
        for i, P in enumerate(self.scene.prims):
            closed[i] = P.kind in CLOSED_SHAPES
        leaving = (v["first.d"] * v["first.ng"]).sum(-1) > 0
        cand &= ~(leaving & closed[v["first.prim"]])
        edge = self._edge_distance(res, v) if bool(cand.any()) else None
        if edge is not None:
            cand &= edge <= c1 + cb + EDGE_SLACK_PX
        idx = torch.nonzero(cand).flatten()
        first = {k: v[k][idx] for k in ("first.d", "first.p", "first.ng", "first.t", "first.prim", "depth")}
        sub = self.hidden_points(first, edge[idx] if edge is not None else c1[idx])
        out = {}
        for k, t in sub.items():
            full = torch.zeros((n, *t.shape[1:]), dtype=t.dtype, device=dev)
            if k.endswith(".surface_id"):
                full -= 1
            full[idx] = t.to(dev)
            out[k] = full
        return out

    def _edge_distance(self, res: AdaptiveResult, v: dict[str, torch.Tensor]) -> torch.Tensor:
        """Film distance (px) of every sample to the nearest silhouette of the pin-hole image, (N,) float64.

        Silhouettes are found on the pixel-corner lattice (level 0 of the sampler, every corner traced):
        a corner is on one where a 4-neighbour sees another surface (or nothing) or a depth more than
        :data:`EDGE_DEPTH_JUMP` apart; the distance is the exact Euclidean distance transform of that
        mask (``scipy.ndimage.distance_transform_edt``), read at each sample's nearest corner.
        """
        S = res.scale
        Wc = (res.stride - 1) // S + 1
        Hc = int(torch.div(res.keys[-1], res.stride, rounding_mode="floor")) // S + 1
        gy, gx = torch.meshgrid(
            torch.arange(Hc, device=res.keys.device) * S,
            torch.arange(Wc, device=res.keys.device) * S,
            indexing="ij",
        )
        ci = res.lookup(gx.flatten(), gy.flatten()).reshape(Hc, Wc)
        sid = v["surface_id"][ci].cpu().numpy()
        z = v["depth"][ci].double().cpu().numpy()
        edge = np.zeros((Hc, Wc), bool)
        for ax in (0, 1):
            a = [slice(None)] * 2
            b = [slice(None)] * 2
            a[ax], b[ax] = slice(1, None), slice(None, -1)
            za, zb = z[tuple(a)], z[tuple(b)]
            jump = (sid[tuple(a)] != sid[tuple(b)]) | (np.abs(za - zb) > EDGE_DEPTH_JUMP * np.minimum(za, zb))
            edge[tuple(a)] |= jump
            edge[tuple(b)] |= jump
        if not edge.any():
            return torch.full((res.keys.numel(),), math.inf, dtype=torch.float64, device=res.keys.device)
        dist = torch.as_tensor(distance_transform_edt(~edge), dtype=torch.float64, device=res.keys.device)
        kx = torch.remainder(res.keys, res.stride)
        ky = torch.div(res.keys, res.stride, rounding_mode="floor")
        cx = torch.div(kx + S // 2, S, rounding_mode="floor").clamp_max(Wc - 1)
        cy = torch.div(ky + S // 2, S, rounding_mode="floor").clamp_max(Hc - 1)
        return dist[cy, cx]

    def _layered(
        self, cols: dict[str, torch.Tensor], v: dict[str, torch.Tensor], rank: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, list[int]]:
        """The first hits plus every kept hidden hit as one table, and its order.

        A hidden sample stands for the same film area as its ray's first hit (film position, weight and
        footprint copied; alpha 1). ``rank`` (N,) is the pixel-major lattice order of the rays; the
        order returned is pixel-major, then front to back (depth), so each deep pixel is sorted front to
        back. Also returns the hidden samples kept per layer.
        """
        parts = {name: [t] for name, t in cols.items()}
        parts["layer"] = [torch.zeros_like(v["surface_id"])]
        ranks, hidden = [rank], []
        for k in range(1, self.settings.layers):
            sel = torch.nonzero(v[f"h{k}.ok"]).flatten()
            hidden.append(int(sel.numel()))
            for name in ("film_xy", "weight", "footprint"):
                parts[name].append(cols[name][sel])
            for name in ("rgb", "depth", "surface_id", "motion", "depth_open", "depth_close"):
                parts[name].append(v[f"h{k}.{name}"][sel])
            parts["alpha"].append(torch.ones(sel.numel(), device=rank.device))
            parts["layer"].append(torch.full_like(sel, k, dtype=torch.int32))
            ranks.append(rank[sel])
        table = {name: torch.cat(p) for name, p in parts.items()}
        r = torch.cat(ranks)
        S2 = (1 << self.settings.aa_levels) ** 2
        # stable sorts: lattice order, then depth, then pixel (the outermost key last)
        order = torch.argsort(r, stable=True)
        order = order[torch.argsort(table["depth"][order], stable=True)]
        order = order[torch.argsort(torch.div(r[order], S2, rounding_mode="floor"), stable=True)]
        return table, order, hidden

    def trace(self) -> SampleBuffer:
        """Trace the frame into point samples (see :meth:`run` for the image as well)."""
        return self.run().samples

    def metadata(self) -> dict[str, Any]:
        """Camera, lens, frame and settings values (JSON-serialisable)."""
        cam = self.camera
        lens, fb = cam.lens, cam.filmback
        return {
            "frame": float(self.frame.time),
            "camera": {
                "world_from_camera": np.asarray(cam.world_from_camera, np.float64).tolist(),
                "filmback_mm": [fb.width_mm, fb.height_mm],
                "offset_mm": [fb.offset_x_mm, fb.offset_y_mm],
                "resolution_px": [fb.width_px, fb.height_px],
                "shutter": [cam.shutter.open, cam.shutter.close],
                "exposure": cam.exposure,
                "clipping_range_mm": list(cam.clipping_range_mm),
            },
            "lens": {
                "focal_length_mm": lens.focal_length_mm,
                "f_number": lens.f_number,
                "focus_distance_mm": lens.focus_distance_mm,
                "aperture_blades": lens.aperture.blades,
            },
            "trace": {
                "aa_levels": self.settings.aa_levels,
                "aa_threshold": self.settings.aa_threshold,
                "max_depth": self.settings.max_depth,
                "overscan_px": self.settings.overscan_px,
                "light_falloff": self.settings.light_falloff,
                **(
                    {"layers": self.settings.layers, "layer_coc_px": self.settings.layer_coc_px}
                    if self.settings.layers > 1
                    else {}
                ),
            },
        }
