#!/usr/bin/env python3
"""synth_braid.py - a braid load test (or a settling history) rendered as red-marker frames, from
an elastica solved here independently of florarch, with exact ground truth.

Usage:
  python synth_braid.py OUT_DIR [--markers 16] [--ei 2e4] [--length-mm 250] [--peak-alpha 4]
         [--up 20] [--down 10] [--set 0.15] [--noise 0.02] [--hide 5,9] [--seed 0]
         [--settle burgers|power] [--records 24] [--fps 5] [--mm-per-px 0.5] [--pull-angle-deg 0]

The rod: straight and upright, clamped at its base (the bottom marker), loaded at its top
marker by a dead force along --pull-angle-deg (0: +x; 90: +y of the images, down). Its shape is the elastica
θ' = M/EI + κ₀, M' = −(t × F), M(L) = 0, integrated by scipy's DOP853 (tolerance 1e-12) and
shot on the clamp moment (brentq, continued from the last frame). The load rises over --up frames to α = F L²/EI = --peak-alpha and falls back to 0
over --down frames; after the peak the rest curvature is --set times the peak's (the
residual set). --noise: each drawn dot is moved by Gaussian noise (per axis) of σ = that fraction of
the dot spacing, on top of the rendering's own noise. --hide: marker ids not drawn in loaded
frames. --settle LAW: instead, --records frames of a braid settling over 180 days, its tip
deflection following the law (tip loads found by bisection), with frame_times.csv.

Dots are drawn as synth_markers.py draws them (supersampled ellipses, texture, blur, noise),
by importing it from this folder. Writes frame_NNN.png, force.csv (time_s,
displacement_mm, force_N at 50 Hz; the frame's load from 0.03 s before its time),
frame_times.csv, gt.csv (frame, marker_id, x_px, y_px, x_mm, y_mm, drawn), meta.json.
"""
import argparse, csv, json, os, sys
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cv2  # noqa: E402
import synth_markers as sm  # noqa: E402

def shoot(m0, ei, f, L, kappa0, dense=False):
    """(θ, M, x, y) from the clamp (θ = π/2, upright) for the clamp moment m0 (DOP853)."""
    fx, fy = f
    def rhs(s, y):
        c, sn = np.cos(y[0]), np.sin(y[0])
        return [y[1] / ei + kappa0(s), -(c * fy - sn * fx), c, sn]
    return solve_ivp(rhs, (0.0, L), [np.pi / 2, m0, 0.0, 0.0], method="DOP853", rtol=1e-10,
                     atol=1e-10, dense_output=dense)


def equilibrium(ei, f, L, kappa0, near=None):
    """The clamp moment with no moment at the tip (continued from `near`, else the root of
    least |M0| over a scan), and the solution (dense)."""
    bound = np.hypot(*f) * L * 1.001 + 1e-12
    tip = lambda v: shoot(v, ei, f, L, kappa0).y[1, -1]
    bracket = None
    if near is not None:
        t0 = tip(near)
        for k in range(40):
            w = bound / 400 * 1.6 ** k
            for v in (near - w, near + w):
                if tip(v) * t0 <= 0:
                    bracket = (min(near, v), max(near, v)); break
            if bracket:
                break
    if bracket is None:
        cand = np.linspace(-bound, bound, 81); vals = [tip(v) for v in cand]
        found = [(cand[i], cand[i + 1]) for i in range(80) if vals[i] * vals[i + 1] <= 0]
        if not found:
            raise SystemExit(f"no equilibrium for force {f}")
        bracket = min(found, key=lambda b: abs(b[0] + b[1]))
    m0 = brentq(tip, *bracket, xtol=1e-10 * bound, rtol=1e-12)
    return m0, shoot(m0, ei, f, L, kappa0, dense=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out"); ap.add_argument("--markers", type=int, default=16)
    ap.add_argument("--ei", type=float, default=2e4); ap.add_argument("--length-mm", type=float, default=250.0)
    ap.add_argument("--peak-alpha", type=float, default=4.0); ap.add_argument("--up", type=int, default=20)
    ap.add_argument("--down", type=int, default=10); ap.add_argument("--set", type=float, default=0.15)
    ap.add_argument("--noise", type=float, default=0.0); ap.add_argument("--hide", default="")
    ap.add_argument("--seed", type=int, default=0); ap.add_argument("--settle", choices=["burgers", "power"])
    ap.add_argument("--records", type=int, default=24); ap.add_argument("--fps", type=float, default=5.0)
    ap.add_argument("--mm-per-px", type=float, default=0.5)
    ap.add_argument("--pull-angle-deg", type=float, default=0.0)
    ap.add_argument("--width", type=int, default=640); ap.add_argument("--height", type=int, default=640)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed); os.makedirs(a.out, exist_ok=True)
    L, ei, M, W, H = a.length_mm, a.ei, a.markers, a.width, a.height
    hidden = {int(v) for v in a.hide.split(",") if v}
    marker_s = np.linspace(0, L, M)
    # The pull direction in the images' mm coordinates (y down) is (cos, sin); here y is up.
    pa = np.deg2rad(a.pull_angle_deg)
    pull = lambda F: (F * np.cos(pa), -F * np.sin(pa))
    tip_angle = []
    straight = lambda s: 0.0
    base_px = (W * 0.3, H - 50.0)
    to_px = lambda x, y: (base_px[0] + x / a.mm_per_px, base_px[1] - y / a.mm_per_px)
    at = lambda sol, s: sol.sol(s)                       # (θ, M, x, y) at arc lengths s

    frames = []                                          # (time_s, force_N, xs, ys) of the markers
    if a.settle is None:
        peak = a.peak_alpha * ei / L ** 2
        loads = [peak * k / a.up for k in range(a.up + 1)] + [peak * (a.down - k) / a.down for k in range(1, a.down + 1)]
        m0, kappa0 = None, straight
        for k, F in enumerate(loads):
            if k == a.up + 1 and a.set > 0:
                grid = np.linspace(0, L, 2001)
                kp = a.set * at(peak_sol, grid)[1] / ei   # the set: a share of the peak's curvature
                kappa0 = lambda s, kp=kp, grid=grid: np.interp(s, grid, kp)
                m0 = None
            m0, sol = equilibrium(ei, pull(F), L, kappa0, m0)
            if k == a.up:
                peak_sol = sol
            st = at(sol, marker_s)
            tip_angle.append(float(np.rad2deg(np.pi / 2 - st[0][-1])))
            frames.append((k / a.fps, F, st[2], st[3]))
    else:
        days = 180.0 * (np.arange(a.records) / (a.records - 1)) ** 1.5
        law = (lambda t: 2.0 + 30.0 * (1 - np.exp(-t / 25.0)) + 0.08 * t) if a.settle == "burgers" \
            else (lambda t: 2.0 + 6.0 * t ** 0.4)
        last = [None]
        for t, want in zip(days, law(days)):
            def excess(F):
                m0, sol = equilibrium(ei, pull(F), L, straight, last[0])
                last[0] = m0
                st = at(sol, marker_s)
                return np.hypot(st[2][-1], st[3][-1] - L) - want
            F = brentq(excess, 1e-9, 3.0 * ei / L ** 2, xtol=1e-9 * ei / L ** 2)
            st = at(equilibrium(ei, pull(F), L, straight, last[0])[1], marker_s)
            frames.append((t * 86400.0, 0.0, st[2], st[3]))
    times = [f[0] for f in frames]

    # Tester log: each frame's load from 0.03 s before its time (so the last reading at or
    # before a frame time is the frame's, whatever the rounding).
    if a.settle is None:
        T = times[-1] + 1.0; tl = np.round(np.arange(0, T + 1e-9, 0.02), 4)
        idx = np.clip(np.searchsorted(np.array(times) - 0.03, tl, side="right") - 1, 0, len(frames) - 1)
        with open(os.path.join(a.out, "force.csv"), "w", newline="") as fh:
            w = csv.writer(fh); w.writerow(["time_s", "displacement_mm", "force_N"])
            for t, i in zip(tl, idx):
                F = frames[i][1] if t >= times[0] - 0.03 else 0.0
                w.writerow([f"{t:.4f}", f"{F * 10:.6f}", f"{F:.9f}"])
    with open(os.path.join(a.out, "frame_times.csv"), "w", newline="") as fh:
        w = csv.writer(fh); w.writerow(["frame", "time_s"])
        w.writerows((k, f"{t:.6f}") for k, t in enumerate(times))

    spacing = L / (M - 1) / a.mm_per_px
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    fib = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), sigmaX=6, sigmaY=0.7)
    tex = 110 + 25 * np.sin(xx / 7 + yy / 5) * np.sin(xx / 5 - yy / 7) + 40 * fib
    light = (0.6 + 0.5 * xx / W) * (1 - 0.35 * (((xx - W / 2) / W) ** 2 + ((yy - H / 2) / H) ** 2))
    gt = []
    for f, (t, F, xs, ys) in enumerate(frames):
        img = np.dstack([tex * 0.85, tex * 0.9, tex]) * light[..., None]
        for m in range(M):
            cx, cy = to_px(xs[m], ys[m])
            sd = a.noise * spacing
            cx, cy = cx + rng.normal(0, sd) if sd else cx, cy + rng.normal(0, sd) if sd else cy
            drawn = not (m in hidden and F > 0)
            if drawn:
                x0, y0, al = sm.coverage(sm.ellipse(5.0, 4.0, 0.3), cx, cy, 6)
                sm.paint(img, x0, y0, al, (35, 40, 200), light)
            gt.append((f, m, round(cx, 4), round(cy, 4), round((cx - base_px[0]) * a.mm_per_px, 5),
                       round((cy - base_px[1]) * a.mm_per_px, 5), int(drawn)))
        for _ in range(4):
            sm.paint(img, *sm.coverage(sm.ellipse(2.5, 2.5, 0), *rng.uniform([0, 0], [W, H]), 3.5), (330, 330, 330))
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
        img = rng.poisson(np.clip(img, 0, 255) * 0.5) / 0.5 + rng.normal(0, 2.0, img.shape)
        cv2.imwrite(os.path.join(a.out, f"frame_{f:03d}.png"), np.clip(img, 0, 255).astype(np.uint8))
    with open(os.path.join(a.out, "gt.csv"), "w", newline="") as fh:
        w = csv.writer(fh); w.writerow(["frame", "marker_id", "x_px", "y_px", "x_mm", "y_mm", "drawn"]); w.writerows(gt)
    meta = dict(ei_n_mm2=ei, length_mm=L, markers=M, peak_alpha=a.peak_alpha, set=a.set if a.settle is None else 0.0,
                noise=a.noise, hidden=sorted(hidden), fps=a.fps, mm_per_px=a.mm_per_px, seed=a.seed,
                settle=a.settle, frames=len(frames), forces_n=[f[1] for f in frames], times_s=times,
                tip_deflection_mm=[float(np.hypot(f[2][-1], f[3][-1] - L)) for f in frames],
                base_px=base_px, pull_angle_deg=a.pull_angle_deg, tip_bend_deg=tip_angle,
                note="y_mm grows downwards as in the images; the rod stands up (towards −y_mm)")
    with open(os.path.join(a.out, "meta.json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    print(json.dumps(dict(frames=len(frames), markers=M, hidden=sorted(hidden))))


if __name__ == "__main__":
    main()
