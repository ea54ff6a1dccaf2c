# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Where D²-OIC's step jitter comes from, and what the design can do about it
#
# On the simulated bench, D²-OIC beats the hand-tuned PID and the SVR feedforward alone on five
# of the six step metrics, but its steady heading jitter is higher than the SVR alone's. This
# notebook is the evidence behind the README's account:
#
# 1. **A spectral budget** of the true motion heading in a long steady run (seed 0), per band,
#    for the SVR alone, the PID and D²-OIC, with the camera's noise and without it (a
#    diagnostic the simulator allows, a rig does not), and of the measurement error itself.
# 2. **Design variants over six benches**, each designed from that bench's own data: the
#    default, a reference model carrying the loop's delay, a VRFT prefilter weighted towards the
#    low frequencies (where the camera's noise is small), the Kalman heading filter (noise
#    levels identified from the data), the filter with the delayed reference model, and the
#    best hand-tuned PI found by a grid search (a peer that uses no VRFT at all).
#
# Set `HELIXOPT_FAST=1` for one bench and a short steady run.

# %%
import dataclasses
import json
import math
import os
from pathlib import Path

import control
import numpy as np
from scipy.signal import welch

from helixopt.control.controllers import D2OIC
from helixopt.sim.loop import simulate
from helixopt.studies import design_workflow as dw
from helixopt.studies.config import StudyConfig, bench_plant
from helixopt.studies.protocols import run_step_tests
from helixopt.studio.report import STEP_KEYS

FAST = os.environ.get("HELIXOPT_FAST", "") not in ("", "0")
OUT = Path(os.environ.get("HELIXOPT_OUTPUT_DIR", "helixopt-demo")) / "heading_jitter"
OUT.mkdir(parents=True, exist_ok=True)
SEEDS = [0] if FAST else [0, 1, 2, 3, 4, 5]
STEADY_S = 12.0 if FAST else 40.0


def study(seed: int) -> StudyConfig:
    """The default study on bench ``seed`` (its smaller workload under ``HELIXOPT_FAST``)."""
    return StudyConfig.fast(seed=seed) if FAST else StudyConfig(seed=seed)


BANDS_HZ = [(0.0, 0.1), (0.1, 0.3), (0.3, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, 50.0)]
METRICS = STEP_KEYS  # the six step metrics of the study's reports


def band_rms_deg(x: np.ndarray, fs: float = 100.0) -> list[float]:
    """RMS of ``x`` (rad) in each band of ``BANDS_HZ``, degrees (Welch, 1024-sample segments)."""
    f, p = welch(x, fs=fs, nperseg=min(1024, x.size))
    df = f[1] - f[0]
    return [math.degrees(math.sqrt(p[(f >= a) & (f < b)].sum() * df)) for a, b in BANDS_HZ]


# %% [markdown]
# ## 1. The spectral budget (seed 0)
#
# Each controller holds a 90° heading for `STEADY_S` seconds; the first 3 s are dropped. The
# step metrics' jitter is the RMS over the last 2.4 s of each step, so bands below about 0.4 Hz
# count only in part and the bands between 0.3 and 4 Hz count fully.

# %%
cfg0 = study(0)
dsg0 = dw.design(cfg0)
budget: dict[str, list[float]] = {}
print("band, Hz".ljust(38) + "".join(f"{a:>4g}-{b:<4g}" for a, b in BANDS_HZ))
for name in ("SVR", "PID", "D2-OIC"):
    for noisy in (True, False):
        loop = cfg0.loop if noisy else dataclasses.replace(cfg0.loop, position_noise=1e-12)
        ctrl = dsg0.controllers()[name]
        rec = simulate(
            bench_plant(cfg0, cfg0.robot), ctrl, STEADY_S, heading=lambda t: math.pi / 2,
            config=loop,
        )  # fmt: skip
        keep = rec.t - rec.t[0] > 3.0
        true = np.unwrap(rec.true_motion_heading[keep])
        label = f"{name} true heading" + ("" if noisy else " (no camera noise)")
        budget[label] = band_rms_deg(true - true.mean())
        print(label.ljust(38) + "".join(f"{v:9.2f}" for v in budget[label]))
        if noisy and name == "SVR":
            err = np.angle(np.exp(1j * (rec.meas_heading[keep] - rec.true_motion_heading[keep])))
            budget["measurement error"] = band_rms_deg(err)
            row = "".join(f"{v:9.2f}" for v in budget["measurement error"])
            print("measurement error".ljust(38) + row)

# %% [markdown]
# ## 2. Design variants over the benches
#
# Every variant is designed from the bench's own data (the same SVR inverse model, then its
# own VRFT experiment and fit); the step tests are the study's four steps.


# %%
def tune_variant(cfg: StudyConfig, data: dict, inverse_map, delay: int, lowpass_hz=None):
    """The study's VRFT with M(z) = z^-delay (1 − a)/(z − a), a = exp(−dt/T) (the ZOH of
    1/(T s + 1), delayed), and optionally the prefilter (1 − M) M F² weighted towards the low
    frequencies, where the camera's heading noise is small (F a first-order low-pass at
    ``lowpass_hz``)."""
    dt = 1.0 / cfg.loop.control_rate
    a = math.exp(-dt / cfg.reference_time_constant)
    M = control.tf([1.0 - a], np.r_[[1.0, -a], np.zeros(delay)], dt)
    prefilter = "standard"
    if lowpass_hz is not None:
        b = math.exp(-2 * math.pi * lowpass_hz * dt)
        lp = control.tf([1.0 - b], [1.0, -b], dt)
        prefilter = (1 - M) * M * lp * lp
    return dw.tune_feedback(data, inverse_map, cfg, reference_model=M, prefilter=prefilter)


def variants(seed: int) -> dict[str, dict[str, float]]:
    """Six-metric means of the study's step tests for each variant on bench ``seed``."""
    cfg = study(seed)
    dsg = dw.design(cfg)
    out = {k: v for k, v in run_step_tests(dsg)["metrics"].items() if k != "open loop"}
    dt = 1.0 / cfg.loop.control_rate
    for label, estimator, delay, lowpass_hz in (
        ("D2-OIC, M with a 60 ms delay", "ls", 6, None),
        ("D2-OIC, low-frequency prefilter", "ls", 0, 0.5),
        ("D2-OIC, Kalman heading", "kalman", 0, None),
        ("D2-OIC, Kalman + delayed M", "kalman", 6, None),
    ):
        c = cfg.replace(loop=dataclasses.replace(cfg.loop, heading_estimator=estimator))
        if estimator == "kalman":
            c = dw.identify_heading_filter(c, dsg.inverse_map)
        data = dw.collect_vrft_data(c, dsg.inverse_map)
        res = tune_variant(c, data, dsg.inverse_map, delay, lowpass_hz)
        d2 = dataclasses.replace(dsg, config=c, vrft=res)
        ctrl = d2.controllers()["D2-OIC"]
        out[label] = run_step_tests(d2, controllers={"x": ctrl})["metrics"]["x"]
    z = control.tf([1.0, 0.0], [1.0], dt)
    pi = control.minreal(0.3 + 1.0 * dt * z / (z - 1), verbose=False)  # the grid's best PI
    ctrl = D2OIC(dsg.inverse_map, pi, dt=dt, feedback_limit=cfg.feedback_limit)
    out["SVR + hand PI (0.3, 1.0)"] = run_step_tests(dsg, controllers={"x": ctrl})["metrics"]["x"]
    return out


runs = [variants(s) for s in SEEDS]
print(f"means over {len(SEEDS)} bench(es)")
print("".ljust(30) + "".join(f"{k.split('_')[0][:9]:>10s}" for k in METRICS) + "  wins")
best = {k: min(np.mean([r[n][k] for r in runs]) for n in ("PID", "SVR")) for k in METRICS}
means: dict[str, dict[str, float]] = {}
for name in runs[0]:
    means[name] = {k: float(np.mean([r[name][k] for r in runs])) for k in METRICS}
    wins = sum(means[name][k] < best[k] for k in METRICS)
    print(name.ljust(30) + "".join(f"{means[name][k]:10.3f}" for k in METRICS) + f"  {wins}/6")

# %% [markdown]
# ## 3. The same step tests through the camera
#
# The vision-off bench measures positions with white noise, which puts heading noise into
# 0.3–4 Hz. The OpenCV tracker's error lies mostly at the field's rotation frequency (the
# rotating helix moves its barycentre). The step tests are run again through the rendered
# microscope and the tracker, on a frame large enough to hold the whole run (1200 × 1200 px at
# 0.75 µm/px), with the same designs.


# %%
def through_camera(seed: int) -> dict[str, dict[str, float]]:
    """The study's step tests of PID, SVR and D²-OIC on bench ``seed``, measured by the tracker."""
    cfg = study(seed)
    dsg = dw.design(cfg)
    loop = dataclasses.replace(
        cfg.loop, vision=True, camera_width=1200, camera_height=1200, um_per_px=0.75
    )
    on_camera = dataclasses.replace(dsg, config=cfg.replace(loop=loop))
    metrics = run_step_tests(on_camera)["metrics"]
    return {k: metrics[k] for k in ("PID", "SVR", "D2-OIC")}


camera_runs = [through_camera(s) for s in SEEDS]
camera_means = {
    name: {k: float(np.mean([r[name][k] for r in camera_runs])) for k in METRICS}
    for name in camera_runs[0]
}
for name, m in camera_means.items():
    print(name.ljust(30) + "".join(f"{m[k]:10.3f}" for k in METRICS))

# %%
summary = {
    "fast": FAST,
    "seeds": SEEDS,
    "bands_hz": BANDS_HZ,
    "budget_deg": budget,
    "means": means,
    "camera_means": camera_means,
}
(OUT / "summary.json").write_text(json.dumps(summary, indent=2))
print(f"wrote {OUT / 'summary.json'}")
