"""Bench: depth filters (time, error to a reference surface, edges), image enhancement measures,
and the accuracy of the tunnel measurements. Single thread. Prints tables.

  .venv/bin/python bench/preprocess.py [--frames N] [--skip-measure] [--perfect-seeds N] [--demo DIR ...]

Depth references:
* simulated walls: hil_mocks.kinect_sim with its default Kinect v2 noise (Fankhauser σz, lateral
  jitter, flying pixels, grazing dropout); reference = the same view rendered noise-free.
* real (7-Scenes kitchen, Kinect v1 640x480): no truth, so the 3 largest planes found by RANSAC
  on each raw frame (pixels within 2 cm, eroded 3 px) are the reference surface.
Edge measure: RMS error within 3 px of a reference depth discontinuity (a >4 % depth jump
between neighbours), and the share of pixels off by >5 cm (smeared edges and flying pixels).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

cv2.setNumThreads(1)
try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass

from tunnelbot.recon import depth_filter as df  # noqa: E402
from tunnelbot.recon import enhance as en  # noqa: E402
from tunnelbot.recon.debris import PileGrid, debris_piles, match_debris  # noqa: E402
from tunnelbot.recon.floor import fit_floor  # noqa: E402
from tunnelbot.recon.measure import MeasureConfig, measure_tunnel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KITCHEN = ROOT.parent / "shared" / "data" / "7scenes-kitchen-a"


def med_ms(fn, reps=15):
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def filters(fx, fy, cx, cy):
    mrf = df.MRFDenoiser()
    cfg = df.DepthFilterConfig(max_incidence=float(np.deg2rad(80.0)))  # every mask on

    def fly(d):
        out = d.copy()
        out[df.flying_pixel_mask(d, fx, fy)] = 0
        return out

    return {
        "none": lambda d, c=None: d,
        "bilateral (cv2 5x5)": lambda d, c=None: df.bilateral_filter(d),
        "MRF (depth only)": lambda d, c=None: mrf(d),
        "MRF + color": lambda d, c=None: mrf(d, c) if c is not None else None,
        "flying-pixel mask": lambda d, c=None: fly(d),
        "chain: masks + MRF": lambda d, c=None: df.preprocess_depth(d, fx, fy, cx, cy, config=cfg),
    }


def edge_band(ref, px=3):
    z = np.where(ref > 0, ref, np.nan)
    jump = np.zeros(ref.shape, bool)
    for a, b in ((z[:, 1:], z[:, :-1]), (z[1:, :], z[:-1, :])):
        j = np.abs(a - b) > 0.04 * np.fmin(a, b)
        if a.shape[1] != ref.shape[1]:
            jump[:, 1:] |= j
            jump[:, :-1] |= j
        else:
            jump[1:, :] |= j
            jump[:-1, :] |= j
    return cv2.dilate(jump.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def errors(out, ref, region=None):
    ok = (out > 0) & (ref > 0)
    if region is not None:
        ok &= region
    e = (out - ref)[ok]
    band = edge_band(ref)
    eb = (out - ref)[ok & band] if region is None else np.array([])
    ef = (out - ref)[ok & ~band] if region is None else e
    rms = lambda x: float(np.sqrt(np.mean(x**2))) * 1e3 if x.size else float("nan")  # noqa: E731
    return rms(ef), rms(eb), 100 * float(np.mean(np.abs(e) > 0.05)) if e.size else float("nan")


def sim_frames(n):
    from tunnelbot.hil_mocks.kinect_sim import KinectNoise, KinectSim
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import DebrisPile, WorldConfig

    w = TunnelWorld(
        WorldConfig(seed=5, length=30.0, debris=(DebrisPile(s=5.0, offset=0.5, height=0.4),), curvature=0.02)
    )
    noisy = KinectSim(w, seed=1, color=True)
    clean = KinectSim(
        w,
        seed=1,
        color=False,
        noise=KinectNoise(axial_scale=0, lateral_px=0, flying_pixel_prob=0, ir_noise=0, grazing_start=np.deg2rad(85)),
    )
    out = []
    for k in range(n):
        T = w.centerline(1.0 + 1.5 * k)
        T[2, 3] += 0.0
        fa = noisy.render(T, 0.1 * k)
        fb = clean.render(T, 0.1 * k)
        out.append((fa.depth / 1000.0, fb.depth / 1000.0, fa.color))
    di = noisy.depth_intrinsics
    return out, (di.fx, di.fy, di.cx, di.cy), w


def kitchen_frames(n):
    out = []
    for k in range(n):
        d = cv2.imread(str(KITCHEN / f"frame-{10 * k:06d}.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
        d[d >= 65535] = 0
        c = cv2.imread(str(KITCHEN / f"frame-{10 * k:06d}.color.jpg"))
        out.append((d / 1000.0, c))
    return out


def plane_reference(d, fx, fy, cx, cy, planes=3):
    import open3d as o3d

    v, u = np.nonzero(d > 0)
    z = d[v, u]
    P = np.column_stack([(u - cx) / fx * z, (v - cy) / fy * z, z])
    ref = np.zeros_like(d)
    region = np.zeros(d.shape, bool)
    idx_all = np.arange(len(P))
    o3d.utility.random.seed(0)  # the same reference planes on every run, so runs compare
    for _ in range(planes):
        if len(idx_all) < 1000:
            break
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[idx_all]))
        (a, b, c, e), inl = pc.segment_plane(0.02, 3, 300)
        inl = idx_all[np.asarray(inl)]
        mask = np.zeros(d.shape, np.uint8)
        mask[v[inl], u[inl]] = 1
        mask = cv2.erode(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), np.ones((7, 7), np.uint8))
        rr, cc = np.nonzero(mask)
        ray = np.column_stack([(cc - cx) / fx, (rr - cy) / fy, np.ones(len(rr))])
        den = ray @ np.array([a, b, c])
        ok = np.abs(den) > 1e-6
        ref[rr[ok], cc[ok]] = -e / den[ok]
        region[rr[ok], cc[ok]] = True
        keep = np.ones(len(idx_all), bool)
        keep[np.searchsorted(idx_all, inl)] = False
        idx_all = idx_all[keep]
    return ref, region


def depth_table(nframes):
    rows = []
    sims, (fx, fy, cx, cy), world = sim_frames(nframes)
    fs = filters(fx, fy, cx, cy)
    kitchen = kitchen_frames(nframes) if KITCHEN.exists() else []
    kf = filters(585.0, 585.0, 320.0, 240.0)
    refs = [plane_reference(d, 585.0, 585.0, 320.0, 240.0) for d, _ in kitchen]
    for name, f in fs.items():
        if name == "MRF + color":  # the simulated color is a 1080p image not registered to depth
            t512 = float("nan")
            sim_err = (float("nan"),) * 3
        else:
            t512 = med_ms(lambda f=f: f(sims[0][0]))
            errs = np.array([errors(f(d), ref) for d, ref, _ in sims])
            sim_err = tuple(np.nanmedian(errs, axis=0))
        if kitchen:
            g = kf[name]
            t640 = med_ms(lambda g=g: g(kitchen[0][0], kitchen[0][1]))
            rerr = np.array(
                [errors(g(d, c), ref, region)[0] for (d, c), (ref, region) in zip(kitchen, refs, strict=True)]
            )
            real = float(np.nanmedian(rerr))
        else:
            t640, real = float("nan"), float("nan")
        rows.append((name, t512, t640, *sim_err, real))
    print("\n## Depth filters (single thread; medians over frames; error in mm)")
    print(f"sim: {nframes} KinectSim views of a curved roadway (512x424), reference = noise-free render")
    print(f"real: {len(kitchen)} 7-Scenes kitchen frames (640x480), reference = 3 RANSAC planes per frame")
    hdr = ("filter", "ms 512x424", "ms 640x480", "sim RMS flat", "sim RMS edge±3px", "sim >5cm %", "real RMS planes")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        print(f"| {r[0]} | " + " | ".join(f"{x:.2f}" if np.isfinite(x) else "—" for x in r[1:]) + " |")
    print("(—: the simulated colour is a 1080p image not registered to the 512x424 depth)")
    return sims, kitchen, world


def enhance_table(sims, kitchen):
    print("\n## Image enhancement (luminance; mean 0..255, entropy bits, noise σ grey levels; means over frames)")
    hdr = ("images", "method", "mean", "entropy", "noise", "ms/frame")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    simc = [s[2] for s in sims if s[2] is not None]
    sets = [(f"sim mine-lit ({simc[0].shape[1]}x{simc[0].shape[0]})", simc)]
    if kitchen:
        k0 = kitchen[0][1]
        sets.append((f"real kitchen ({k0.shape[1]}x{k0.shape[0]})", [c for _, c in kitchen]))
    for label, imgs in sets:
        for name, fn in [("original", lambda x: x), *en.METHODS.items()]:
            ms = np.array([list(en.measure(fn(i)).to_dict().values()) for i in imgs])
            t = med_ms(lambda fn=fn, im=imgs[0]: fn(im), reps=5)
            mean, ent, noise = ms.mean(axis=0)
            print(f"| {label} | {name} | {mean:.1f} | {ent:.3f} | {noise:.2f} | {t:.1f} |")


def measure_table():
    import open3d as o3d
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import DebrisPile, WorldConfig

    print("\n## Measurements on a dense sample of the simulated world surface (stand-in for the fused map)")
    hdr = ("world", "quantity", "n", "median error", "worst error")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    worlds = {
        "straight, arch, slope 0.02, cross 0.03, props": WorldConfig(
            seed=3, length=20.0, slope=0.02, cross_slope=0.03,
            debris=(DebrisPile(s=6.0, offset=0.6, length=1.2, width=1.0, height=0.35),
                    DebrisPile(s=12.0, offset=-0.7, length=1.6, width=1.1, height=0.5)),
        ),
        "curved 0.03/m, rectangular": WorldConfig(
            seed=4, length=25.0, curvature=0.03, curve_start=5.0, section="rectangular",
            debris=(DebrisPile(s=8.0, offset=-0.5, height=0.3), DebrisPile(s=15.0, offset=0.8, height=0.6,
                                                                           length=1.5, width=1.2)),
        ),
    }  # fmt: skip
    piles = []
    for label, cfg in worlds.items():
        w = TunnelWorld(cfg)
        mesh = w.mesh_legacy(colored=False)
        o3d.utility.random.seed(1)
        P = np.asarray(mesh.sample_points_uniformly(number_of_points=int(mesh.get_surface_area() * 3000)).points)
        path = np.array([w.centerline(float(s))[:3, 3] for s in np.arange(0.5, cfg.length - 0.5, 0.25)])
        m = measure_tunnel(P, path=path)
        tr = w.truth()
        verr = []
        plane = debris_piles(P, m.floor, floor_method="plane")
        for d in tr["debris"]:

            def near(objs, d=d):
                return min(objs, key=lambda ob: np.hypot(ob.centre[0] - d["centre"][0], ob.centre[1] - d["centre"][1]))

            o, op = near(m.objects), near(plane)
            verr.append(100 * (o.volume_m3 / d["volume_m3"] - 1))
            piles.append((label.split(",")[0], d["index"], d["volume_m3"], o, op))
        aerr, werr, herr = [], [], []
        for sec in m.sections:
            sw, _ = w.project(np.array([sec.centre[0]]), np.array([sec.centre[1]]))
            if not 0.5 < sw[0] < cfg.length - 0.5:
                continue
            t = w.cross_section(float(sw[0]))
            aerr.append(100 * (sec.area_m2 / t["area_m2"] - 1))
            werr.append(100 * (sec.width_m - t["width_m"]))
            herr.append(100 * (sec.height_m - t["height_m"]))
        for q, e, unit in (("debris volume", verr, "%"), ("section area", aerr, "%"), ("section width", werr, "cm"),
                           ("section height", herr, "cm")):  # fmt: skip
            e = np.asarray(e)
            print(f"| {label} | {q} | {len(e)} | {np.median(e):+.2f} {unit} | {e[np.argmax(np.abs(e))]:+.2f} {unit} |")
    print("\n## Debris piles: floor under the pile by kriging (default) vs a plane through the ring around it")
    hdr = ("world", "pile", "true m³", "measured m³", "±1σ m³", "error %", "error/σ", "plane m³", "plane error %")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for wl, i, tv, o, op in piles:
        sg = o.volume_sigma_m3 or float("nan")
        e, ep = 100 * (o.volume_m3 / tv - 1), 100 * (op.volume_m3 / tv - 1)
        print(f"| {wl} | {i} | {tv:.4f} | {o.volume_m3:.4f} | {sg:.4f} | {e:+.2f} | "
              f"{(o.volume_m3 - tv) / sg:+.2f} | {op.volume_m3:.4f} | {ep:+.2f} |")  # fmt: skip


def fused_table(demo_dirs: list[str]) -> None:
    """The same measurements on fused maps: the output directories of ``tunnelbot demo`` runs."""
    import json

    import open3d as o3d
    from tunnelbot.recon.report import truth_section

    print("\n## Measurements on the fused map of `tunnelbot demo` runs (odometry-seeded ICP + TSDF)")
    budgets: list[str] = []
    hdr = ("run", "quantity", "n", "median |error|", "worst error", "worst at (world s)")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for d in map(Path, demo_dirs):
        P = np.asarray(o3d.io.read_point_cloud(str(d / "map.ply")).points)
        truth = json.loads((d / "truth.json").read_text())
        path = np.loadtxt(d / "trajectory.tum", ndmin=2)[:, 1:4]
        m = measure_tunnel(P, path=path)
        rows = {"section area": [], "section clear area": [], "section width": [], "section height": []}
        for sec in m.sections:
            t = truth_section(truth, sec.centre)
            if t is None:
                continue
            rows["section area"].append((t["s"], 100 * (sec.area_m2 / t["area_m2"] - 1), "%"))
            rows["section clear area"].append((t["s"], 100 * (sec.clear_area_m2 / t["clear_area_m2"] - 1), "%"))
            rows["section width"].append((t["s"], 100 * (sec.width_m - t["width_m"]), "cm"))
            rows["section height"].append((t["s"], 100 * (sec.height_m - t["height_m"]), "cm"))
        pairs = match_debris([o.centre for o in m.objects], [t["centre"] for t in truth["debris"]])
        rows["debris volume"] = [
            (t.get("s"), 100.0 * (m.objects[p[0]].volume_m3 / t["volume_m3"] - 1.0), "%")
            for t, p in zip(truth["debris"], pairs, strict=True)
            if p is not None
        ]
        rows["debris not found"] = [(0.0, float(sum(p is None for p in pairs)), "")]
        known = [np.asarray(t["centre"][:2]) for t in truth["debris"] + truth.get("obstacles", [])]
        spurious = [o for o in m.objects if all(np.hypot(*(np.asarray(o.centre[:2]) - c)) > 0.8 for c in known)]
        rows["spurious floor objects"] = [(0.0, float(len(spurious)), "")]
        if (d / "world.yaml").is_file():  # the same piles on a perfect map: what the hidden floor alone costs
            rows["debris volume, perfect map"] = _perfect_map_debris(d / "world.yaml")
        for q, r in rows.items():
            if not r:
                continue
            e = np.array([x[1] for x in r])
            k = int(np.argmax(np.abs(e)))
            u = r[0][2]
            at = f"s={r[k][0]:.1f} m" if q.startswith(("section", "debris volume")) else ""
            print(f"| {d.name} | {q} | {len(e)} | {np.median(np.abs(e)):.2f} {u} | {e[k]:+.2f} {u} | {at} |")
        budgets += _debris_budget(d, P, m)
    if budgets:
        print("\n## Where each pile's volume error comes from (% of the true volume; the terms add up to the error)")
        print("floor: the kriged floor under the region against the world's; seen/unseen: the map's surface over seen")
        print("cells and the nearest-neighbour fill of unseen ones against the world's; outside: true pile volume")
        print("outside the region summed; grid: the 5 cm cell quadrature of the true pile. The map's vertical")
        print("offset near the pile (median over the visible floor within 0.8 m) is taken out of floor and surface.")
        hdr = ("run", "pile s", "error", "floor", "seen", "unseen (share)", "outside", "grid", "map offset")
        print("| " + " | ".join(hdr) + " |")
        print("|" + "---|" * len(hdr))
        for b in budgets:
            print(b)


def _debris_budget(d: Path, P: np.ndarray, m) -> list[str]:
    """Rows splitting each pile's volume error by source, for a run whose world file is known."""
    from scipy import ndimage
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import load_world

    if not (d / "world.yaml").is_file():
        return []
    w = TunnelWorld(load_world(d / "world.yaml"))
    grids: list[PileGrid] = []
    objs = debris_piles(P, m.floor, line=m.line, cell=MeasureConfig().cell, grids=grids)
    rows = []
    for pile, t in zip(w.piles, w.debris, strict=True):
        dist = [np.hypot(o.centre[0] - pile.cx, o.centre[1] - pile.cy) for o in objs]
        if not dist or min(dist) > 0.8:
            rows.append(f"| {d.name} | {t['s']:.1f} | not found | | | | | | |")
            continue
        g = grids[int(np.argmin(dist))]
        xyz = g.world_points()
        x, y = xyz[..., 0], xyz[..., 1]
        zf = w.floor_height(x.ravel(), y.ravel(), debris=False).reshape(x.shape)
        hf = g.plane.height(np.stack([x, y, zf], axis=-1))
        ph = pile.height(x, y)  # this pile's true height above the floor
        seen = np.isfinite(g.height)
        near = ndimage.distance_transform_edt(~g.region) * g.cell < 0.8
        ring = seen & ~g.region & near & (ph <= 0)
        off = float(np.median(g.height[ring] - hf[ring])) if ring.any() else 0.0
        c2, tv = g.cell**2, t["volume_m3"]
        reg = g.region
        terms = {
            "floor": -np.sum((g.floor - off - hf)[reg]),
            "seen": np.sum((g.height - off - hf - ph)[reg & seen]),
            "unseen": np.sum((g.filled - off - hf - ph)[reg & ~seen]),
            "outside": -np.sum(ph[~reg]),
        }
        pct = {k: 100 * v * c2 / tv for k, v in terms.items()}
        grid = 100 * (np.sum(ph) * c2 / tv - 1)
        err = 100 * (objs[g.index].volume_m3 / tv - 1)
        share = np.count_nonzero(reg & ~seen) / max(1, np.count_nonzero(reg))
        rows.append(
            f"| {d.name} | {t['s']:.1f} | {err:+.1f} % | {pct['floor']:+.1f} | {pct['seen']:+.1f} | "
            f"{pct['unseen']:+.1f} ({100 * share:.0f} %) | {pct['outside']:+.1f} | {grid:+.1f} | {1000 * off:+.0f} mm |"
        )
    return rows


def perfect_map_table(seeds: int) -> None:
    """The debris error on perfect and exact-ray maps of ``seeds`` demo worlds: what no fusion can remove."""
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import WorldConfig
    from tunnelbot.robot.demo_twins import demo_world
    from tunnelbot.typed_yaml import from_mapping

    print(f"\n## Debris volume on perfect and exact-ray maps of the 24 m demo world, seeds 1-{seeds} (% of true)")
    print("perfect: every surface seen and exact but the floor under a pile, kriged from the floor around it.")
    print("exact rays: the Kinect's rays (every 2nd pixel, 0.5-4.5 m) from the demo's stops every 0.5 m, exact")
    print("poses, no noise: forward only, or also looking back every 2 m from 6 m in (`--look-back 2`).")
    print("'true floor': the same volumes measured against the world's floor under each pile.")
    rows: dict[str, list] = {"perfect surface": [], "exact rays, forward": [], "exact rays, look-back every 2 m": []}
    for seed in range(1, seeds + 1):
        w = TunnelWorld(from_mapping(WorldConfig, demo_world(24.0, seed), source=f"demo world {seed}"))
        rows["perfect surface"] += _perfect_map_errors(w)
        rows["exact rays, forward"] += _exact_ray_errors(w, look_back=None)
        rows["exact rays, look-back every 2 m"] += _exact_ray_errors(w, look_back=2.0)
    hdr = ("map", "piles", "median abs error", "mean", "worst", "within 5 %", "median 1σ", "beyond 2σ",
           "true floor: median abs", "true floor: within 5 %")  # fmt: skip
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for name, r in rows.items():
        e, s, f = (np.array([x[k] for x in r]) for k in range(3))
        print(f"| {name} | {len(e)} | {np.median(np.abs(e)):.2f} % | {e.mean():+.2f} % | "
              f"{e[np.argmax(np.abs(e))]:+.1f} % | {np.sum(np.abs(e) < 5)}/{len(e)} | {np.median(s):.2f} % | "
              f"{np.sum(np.abs(e) > 2 * s)}/{len(e)} | {np.median(np.abs(f)):.2f} % | "
              f"{np.sum(np.abs(f) < 5)}/{len(f)} |")  # fmt: skip


def _pile_errors(
    w, P: np.ndarray, path: np.ndarray | None, only: int | None = None
) -> list[tuple[float, float, float]]:
    """(error %, 1σ %, error % against the world's floor) of each of ``w``'s piles on the map ``P``
    (of pile ``only`` alone, when given)."""
    if path is None:
        floor = fit_floor(P, np.array([0.0, 0.0, 1.0]))
        line = None
    else:
        m = measure_tunnel(P, path=path)
        floor, line = m.floor, m.line
    grids: list[PileGrid] = []
    objs = debris_piles(P, floor, line=line, cell=MeasureConfig().cell, grids=grids)
    out = []
    for i, (pile, truth) in enumerate(zip(w.piles, w.debris, strict=True)):
        if only is not None and i != only:
            continue
        k = int(np.argmin([np.hypot(o.centre[0] - pile.cx, o.centre[1] - pile.cy) for o in objs]))
        o, g = objs[k], grids[k]
        xyz = g.world_points()
        zf = w.floor_height(xyz[..., 0].ravel(), xyz[..., 1].ravel(), debris=False).reshape(xyz.shape[:2])
        hf = g.plane.height(np.concatenate([xyz[..., :2], zf[..., None]], axis=-1))
        floor_err = float(np.sum((g.floor - hf)[g.region])) * g.cell**2  # kriged minus true floor, summed
        tv = truth["volume_m3"]
        out.append((100 * (o.volume_m3 / tv - 1), 100 * (o.volume_sigma_m3 or float("nan")) / tv,
                    100 * ((o.volume_m3 + floor_err) / tv - 1)))  # fmt: skip
    return out


def _perfect_map_errors(w) -> list[tuple[float, float, float]]:
    """:func:`_pile_errors` of each pile measured on its exact floor surface (1 cm grid, 3.6 m square)."""
    out = []
    g = np.arange(-1.8, 1.8, 0.01)
    A, B = np.meshgrid(g, g)
    for k, pile in enumerate(w.piles):
        x, y = pile.cx + A.ravel(), pile.cy + B.ravel()
        pts = np.column_stack([x, y, w.floor_height(x, y)])
        out += _pile_errors(w, pts, None, only=k)  # the square may hold only this pile
    return out


def _exact_ray_errors(w, look_back: float | None) -> list[tuple[float, float, float]]:
    """:func:`_pile_errors` on the points the Kinect's rays hit from the demo's stops near each pile."""
    from tunnelbot.hil_mocks.kinect_camera import DEFAULT_DEPTH_INTRINSICS as K
    from tunnelbot.hil_mocks.sim_config import SimConfig, transform_from_xyz_rpy

    sc = SimConfig()
    T_base_cam = transform_from_xyz_rpy(sc.kinect_xyz, sc.kinect_rpy)
    u, v = np.meshgrid(np.arange(0, K.width, 2), np.arange(0, K.height, 2))
    rays = np.column_stack([((u - K.cx) / K.fx).ravel(), ((v - K.cy) / K.fy).ravel(), np.ones(u.size)])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    piles = [p.cfg.s for p in w.piles]
    pts = []
    for s in np.arange(0.5, w.length - 1.0, 0.5):
        heads = [0.0] if any(-1.5 < p - s < 5.0 for p in piles) else []
        back = look_back is not None and s >= 6.0 and abs(s / look_back - round(s / look_back)) < 1e-6
        heads += [np.pi] if back and any(-5.0 < p - s < 1.5 for p in piles) else []
        for h in heads:
            T = w.centerline(float(s))
            c, sn = np.cos(h), np.sin(h)
            T[:3, :3] = T[:3, :3] @ np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            Tc = T @ T_base_cam
            d = rays @ Tc[:3, :3].T
            t, _ = w.raycast(np.broadcast_to(Tc[:3, 3], d.shape), d)
            z = t * rays[:, 2]
            ok = np.isfinite(t) & (z > 0.5) & (z < 4.5)
            pts.append(Tc[:3, 3] + t[ok, None] * d[ok])
    path = np.array([w.centerline(float(s))[:3, 3] for s in np.arange(0.0, w.length, 0.25)])
    return _pile_errors(w, np.concatenate(pts), path)


def _perfect_map_debris(world_yaml: Path) -> list[tuple[float, float, str]]:
    """Volume errors (%) of the world's piles measured on its exact floor surface.

    Everything is seen except what no camera can see: the floor under a pile. The world's
    floor has 1 cm RMS bumps of 0.3-2 m, so the part under a pile differs from the kriged
    floor by what this row shows, whatever the map.
    """
    from tunnelbot.hil_mocks.world import TunnelWorld
    from tunnelbot.hil_mocks.world_config import load_world

    w = TunnelWorld(load_world(world_yaml))
    return [(t["s"], err, "%") for t, (err, _, _) in zip(w.debris, _perfect_map_errors(w), strict=True)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--skip-measure", action="store_true")
    ap.add_argument("--demo", metavar="DIR", nargs="*", default=[], help="also measure these `tunnelbot demo` outputs")
    ap.add_argument("--perfect-seeds", type=int, default=16, metavar="N",
                    help="debris on perfect and exact-ray maps of the demo worlds of seeds 1..N (0: skip)")  # fmt: skip
    args = ap.parse_args(argv)
    if not 0 <= args.perfect_seeds <= 1000:
        ap.error(f"--perfect-seeds: expected 0 to 1000 worlds, found {args.perfect_seeds}")
    for d in args.demo:
        if not (Path(d) / "map.ply").is_file() or not (Path(d) / "truth.json").is_file():
            ap.error(f"--demo {d}: expected a `tunnelbot demo --out` directory (map.ply, truth.json)")
    sims, kitchen, _ = depth_table(args.frames)
    enhance_table(sims, kitchen)
    if not args.skip_measure:
        measure_table()
        if args.perfect_seeds:
            perfect_map_table(args.perfect_seeds)
        if args.demo:
            fused_table(args.demo)
    return 0


if __name__ == "__main__":
    sys.exit(main())
