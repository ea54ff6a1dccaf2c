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
# # SVR inverse motion model and TS→HS transfer (paper Figs. 8 and 14)
#
# The feedforward controller of D²-OIC is an inverse model: given the direction the robot
# should move in, which field rotation-axis angle to command (eq. 18). We
#
# 1. acquire the paper's protocol through the simulated plant (`sim.acquisition.acquire`:
#    62 field-axis angles equally spaced in (−π, π], the motion direction of each set by least
#    squares) for the TS robot,
# 2. fit `DirectionInverseMap` (a two-output weighted ε-SVR on (cos, sin)) with an 80/20
#    split and a grid search with cross-validation, for the RBF and the sigmoid kernel, and
#    compare their test RMSE (Fig. 8),
# 3. collect 20 sets from the HS robot and retrain with the transfer weights of eqs. 26–27 for
#    TS:HS = 1:1, 4:6, 3:7, 1:9 (Fig. 14 a–d), scoring each on held-out HS data.
#
# `HELIXOPT_FAST=1` shrinks the workload (fewer points per set, fewer repetitions, a smaller
# grid). Figures and a JSON summary go to `$HELIXOPT_OUTPUT_DIR` (default `notebooks/_output`).

# %%
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from sklearn.model_selection import GridSearchCV, KFold, train_test_split

from helixopt.core.checks import wrap_angle
from helixopt.datadriven.inverse_model import DirectionInverseMap
from helixopt.datadriven.svr import WeightedSVR
from helixopt.datadriven.transfer import TRANSFER_RATIOS, transfer_weights
from helixopt.sim.acquisition import acquire

FAST = os.environ.get("HELIXOPT_FAST", "0") == "1"
OUT = Path(os.environ.get("HELIXOPT_OUTPUT_DIR", "notebooks/_output"))
OUT.mkdir(parents=True, exist_ok=True)
POINTS_PER_SET = 20 if FAST else 320  # 62 × 320 ≈ 20000 points, as in the paper
REPEATS = 2 if FAST else 4  # independent acquisitions (seeds) pooled for training
print(f"FAST={FAST}: {POINTS_PER_SET} points per set, {REPEATS} acquisitions per robot")


# %% [markdown]
# ## 1. Acquisition (TS)
# Each acquisition gives 62 (motion angle, command angle) pairs; we pool a few seeds.


# %%
def collect(robot: str, n_sets: int, seeds) -> tuple[np.ndarray, np.ndarray]:
    motion, command = [], []
    for s in seeds:
        d = acquire(robot, n_sets=n_sets, points=n_sets * POINTS_PER_SET, seed=int(s))
        motion.append(d.motion_angle)
        command.append(d.command_angle)
    return np.concatenate(motion), np.concatenate(command)


ts_motion, ts_command = collect("TS", 62, range(REPEATS))
open_loop_error = np.rad2deg(np.abs(wrap_angle(ts_motion - ts_command)))
print(
    f"TS: {ts_motion.size} samples; open-loop direction error max {open_loop_error.max():.1f} deg"
)

# %% [markdown]
# ## 2. RBF vs sigmoid (Fig. 8)
# Grid search with 5-fold CV on the 80 % training part, scored on (cos, sin) targets; the
# test RMSE is the angular error of the returned command angle.


# %%
def cs(a):
    return np.column_stack([np.cos(a), np.sin(a)])


m_tr, m_te, c_tr, c_te = train_test_split(ts_motion, ts_command, test_size=0.2, random_state=0)
grids = {
    "rbf": {
        "C": [1.0, 10.0] if FAST else [0.3, 1.0, 3.0, 10.0, 30.0],
        "epsilon": [0.01, 0.05] if FAST else [0.005, 0.01, 0.03, 0.1],
        "gamma": ["scale", 2.0] if FAST else ["scale", 0.5, 2.0, 5.0],
    },
    "sigmoid": {
        "C": [1.0, 10.0] if FAST else [0.3, 1.0, 3.0, 10.0, 30.0],
        "epsilon": [0.01, 0.05] if FAST else [0.005, 0.01, 0.03, 0.1],
        "gamma": [0.1, 0.5] if FAST else [0.05, 0.1, 0.3, 0.5],
        "coef0": [0.0] if FAST else [0.0, -0.5],
    },
}
results = {}
for kernel, grid in grids.items():
    search = GridSearchCV(
        WeightedSVR(kernel=kernel), grid, cv=KFold(3 if FAST else 5, shuffle=True, random_state=0)
    ).fit(cs(m_tr), cs(c_tr))
    inv = DirectionInverseMap(kernel=kernel, **search.best_params_).fit(m_tr, c_tr)
    err = wrap_angle(inv.predict(m_te) - c_te)
    results[kernel] = {
        "best_params": {k: v for k, v in search.best_params_.items()},
        "test_rmse_deg": float(np.rad2deg(np.sqrt(np.mean(err**2)))),
        "model": inv,
    }
    print(
        f"{kernel:>8}: best {search.best_params_}, test RMSE "
        f"{results[kernel]['test_rmse_deg']:.2f} deg"
    )

# %%
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
grid_m = np.linspace(-np.pi, np.pi, 361)
ax1.plot(np.rad2deg(m_te), np.rad2deg(c_te), "o", ms=4, label="test")
for kernel, style in (("rbf", "-"), ("sigmoid", "--")):
    ax1.plot(
        np.rad2deg(grid_m),
        np.rad2deg(results[kernel]["model"].predict(grid_m)),
        style,
        label=f"{kernel} prediction",
    )
ax1.set_xlabel("motion angle (deg)")
ax1.set_ylabel("command angle (deg)")
ax1.legend()
ax2.bar(list(results), [results[k]["test_rmse_deg"] for k in results])
ax2.set_ylabel("test RMSE (deg)")
fig.suptitle("Inverse motion model of the TS (cf. Fig. 8)")
fig.savefig(OUT / "svr_fig8_kernels.png", dpi=100)

# %% [markdown]
# ## 3. Transfer to the HS (Fig. 14 a–d)
# 20 new sets from the HS (the paper collected 20), and a separate HS acquisition over all 62
# angles as the test set. For each TS:HS ratio, `transfer_weights` gives the new samples
# weight α and the TS samples near them 1 − α (vicinity: the default radius, the median
# spacing of the new samples); TS samples outside every vicinity keep weight 1.

# %%
best = results["rbf"]["best_params"]
hs_motion, hs_command = collect("HS", 20, [100])
hs_test_m, hs_test_c = collect("HS", 62, [200])


def hs_rmse(model) -> float:
    return float(
        np.rad2deg(np.sqrt(np.mean(wrap_angle(model.predict(hs_test_m) - hs_test_c) ** 2)))
    )


transfer = {"TS only": hs_rmse(results["rbf"]["model"])}
models = {}
for ratio in TRANSFER_RATIOS:
    ts_set = transfer_weights(
        ts_motion, hs_motion, ratio, metric="angle", old_y=ts_command, new_y=hs_command
    )
    inv = DirectionInverseMap(kernel="rbf", **best).fit(
        ts_set.X, ts_set.y, sample_weight=ts_set.weights
    )
    label = f"{ratio[0]}:{ratio[1]}"
    models[label] = inv
    transfer[label] = hs_rmse(inv)
transfer["HS only (20 sets)"] = hs_rmse(
    DirectionInverseMap(kernel="rbf", **best).fit(hs_motion, hs_command)
)
for k, v in transfer.items():
    print(f"{k:>18}: HS test RMSE {v:.2f} deg")

# %%
fig, axes = plt.subplots(1, 4, figsize=(14, 3.6), sharey=True)
for ax, (label, inv) in zip(axes, models.items(), strict=True):
    ax.plot(np.rad2deg(hs_test_c), np.rad2deg(inv.predict(hs_test_m)), ".", ms=4)
    ax.plot([-180, 180], [-180, 180], "r-", lw=1)
    ax.set_title(f"TS:HS {label}, RMSE {transfer[label]:.1f}°")
    ax.set_xlabel("command (deg)")
axes[0].set_ylabel("model (deg)")
fig.suptitle("Adaptive transfer SVR (cf. Fig. 14 a–d)")
fig.savefig(OUT / "svr_fig14_transfer.png", dpi=100)

# %%
summary = {
    "fast": FAST,
    "data": "helixopt.sim.acquisition.acquire (simulated plant)",
    "n_ts_samples": int(ts_motion.size),
    "kernels": {k: {kk: vv for kk, vv in v.items() if kk != "model"} for k, v in results.items()},
    "transfer_hs_rmse_deg": transfer,
}
(OUT / "svr_inverse_model.json").write_text(json.dumps(summary, indent=2, default=str))
print(json.dumps(summary["transfer_hs_rmse_deg"]))

# %% [markdown]
# **Reading the numbers.** On the simulated plant (full workload, seed 0 … 3) the RBF and
# sigmoid kernels reach similar test RMSE (≈10.4° vs ≈10.7°; the paper's Fig. 8 also favours
# RBF). Weighting the HS samples in always improves on the TS-only model on HS test data, and
# more so as α grows (1:9 best among the ratios). Here the 20 HS sets span all directions, so an
# HS-only model is already competitive; the transfer pays off when the new data are few or cover
# part of the range — `transfer_weights` then keeps the old samples outside the new data's
# vicinity at weight 1. The paper picked 4:6 from step tests on hardware, not from this RMSE.
