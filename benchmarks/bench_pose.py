"""Real-time figures of the pose DS (position + orientation) and its coupling.

Run:  python benchmarks/bench_pose.py [--quick] [--coupling-only] [--data SPEC ...]
                                      [--figures DIR] [--powers P ...] [--part-settings]
                                      [--tube-widths W ...]

The real-time figures are measured on the first dataset (default builtin:pose6d); the
coupling section runs on every dataset (default builtin:pose6d and the two RoboTasks
recordings, builtin:robottasks-pouring and builtin:robottasks-openbox) and writes one figure
per dataset, position and orientation error against time under ``coupling="time"`` and
``"none"``, to DIR (default benchmarks/pose). ``--powers`` also measures the calibration
weight's exponent p (``stableds.ds.pose.CLOCK_WEIGHT_POWER``) from the demo starts.
``--part-settings`` refits each dataset with the orientation part's and then the position
part's LPV-DS under off_data ∈ {"contract", "mixture"} × temperature ∈ {"auto", 1} (the other
part at the defaults) and prints gap and accuracy for ``coupling="time"`` and ``"none"``;
``--tube-widths`` refits the pose DS (orientation part at temperature 1) with the off-data
tube's relative width ``stableds.ds.base.OFF_DATA_WIDTH`` set to each W for both parts (also
the far-start gaps).

Prints
* fit time of PoseDS (default learners, or small fixed-K learners with --quick);
* the cost of one pose evaluation ``model.predict(x)`` (x of shape (7,)), as the minimum
  over many short timing runs (robust to other processes) and as the mean of one long run;
* a 1 kHz control loop over 10 s (10⁴ steps): ``v = model.predict(x)`` then
  ``x = space.retract(x, v, 1 ms)``, wall time (target: < 10 s, i.e. faster than real time);
* ``stableds.rollout.rollout`` of the same 10⁴ steps (RK4 and Euler) from one start;
* convergence of rollouts from the demo starts and from 20 random poses;
* the coupling of position and orientation (issue 17): for the same learned parts under
  ``PoseDS(coupling="time")`` (the default), ``"arrival"`` and ``"none"``, from every demo
  start the times at which the position and the orientation reach their tolerances and
  their gap |T_p − T_o| / max(T_p, T_o); the orientation accuracy along the path against
  the demonstrations: angular-velocity RMSE at the demo samples and the orientation (and
  position) error between reproduction and demonstration at matched times
  (:func:`stableds.metrics.time_aligned`); the clock rate σ at the demonstration samples
  (quantiles; σ = 1 leaves the fitted orientation field); and the arrival gaps from 20
  random poses (30-100 % of the demonstrations' reach from the target, turned 30-150° from
  its orientation).
"""

from __future__ import annotations

import argparse
import time
import timeit
import warnings
from pathlib import Path

import numpy as np

from stableds.data import length_unit, load_data
from stableds.ds import base as ds_base
from stableds.ds import pose as pose_module
from stableds.ds.lpvds import LPVDS
from stableds.ds.pose import COUPLINGS, PoseDS
from stableds.ds.spaces import PoseSpace
from stableds.math import quaternion as quat
from stableds.metrics import pose_time_to_tolerance, time_aligned
from stableds.plotting import plot_pose_errors
from stableds.rollout import rollout

DATASETS = ("builtin:pose6d", "builtin:robottasks-pouring", "builtin:robottasks-openbox")


def arrival_gaps(model: PoseDS, starts: np.ndarray, dt: float):
    """Rollouts from ``starts`` and, per start, the times (T_p, T_o) from which position and
    orientation stay within tolerance and the gap |T_p − T_o| / max(T_p, T_o)."""
    res = rollout(model, starts, dt=dt, max_steps=20000, tol=model.position_tol)
    arrivals, gaps = [], []
    for t, X in zip(res.times, res.positions, strict=True):
        pos, ang = PoseSpace.errors(X, res.target)
        tp = t[np.flatnonzero(pos > model.position_tol)[-1] + 1]
        to = t[np.flatnonzero(ang > model.angle_tol)[-1] + 1]
        arrivals.append((tp, to))
        gaps.append(abs(tp - to) / max(tp, to))
    return res, arrivals, np.array(gaps)


def path_accuracy(model: PoseDS, demos, res) -> tuple[float, np.ndarray, np.ndarray]:
    """Angular-velocity RMSE at the demo samples; orientation and position errors between
    reproduction and demonstration at matched times (:func:`stableds.metrics.time_aligned`)."""
    aligned = time_aligned(res, list(demos.times))
    ang_err = np.concatenate([quat.angle(a[:, 3:], np.asarray(q)) for a, q in
                              zip(aligned, demos.quaternions, strict=True)])
    pos_err = np.concatenate([np.linalg.norm(a[:, :3] - np.asarray(p), axis=1) for a, p in
                              zip(aligned, demos.positions, strict=True)])
    rmse = quat.angular_velocity_rmse(model.predict(demos.X)[:, 3:],
                                      np.concatenate(demos.angular_velocities))
    return rmse, ang_err, pos_err


def random_starts(model: PoseDS, n: int, seed: int = 11) -> np.ndarray:
    """``n`` poses at 30-100 % of the demonstrations' reach from the target, in random
    directions, turned 30-150° from the target orientation about random axes."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    p = model.attractor_[:3] + rng.uniform(0.3, 1.0, (n, 1)) * model.clock_reach_ * direction
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turn = np.deg2rad(rng.uniform(30.0, 150.0, (n, 1))) * axis
    q = quat.multiply(quat.from_rotation_vector(turn), model.attractor_[3:])
    return np.hstack([p, q])


def coupling_variants(model: PoseDS) -> dict[str, PoseDS]:
    """The same fitted parts under each coupling: the calibrated clock ("time"), the raw
    clock over the whole path ("arrival") and none."""
    data = model.to_dict()
    return {c: PoseDS.from_dict({**data, "params": {**data["params"], "coupling": c}})
            for c in COUPLINGS}


def coupling_section(model: PoseDS, demos, figure: Path | None = None,
                     unit: str | None = None, n_random: int = 20) -> None:
    variants = coupling_variants(model)
    free = variants["none"].predict(demos.X)
    for name in ("time", "arrival"):
        sigma = variants[name].clock_rate(demos.X, free)
        print(f"clock rate σ at the {len(sigma)} demo samples (coupling={name}): quantiles "
              f"5/25/50/75/95 % = "
              f"{np.round(np.quantile(sigma, [0.05, 0.25, 0.5, 0.75, 0.95]), 3).tolist()}")
    others = random_starts(model, n_random)
    results = {}
    for name, m in variants.items():
        t0 = time.process_time()
        res, arrivals, gaps = arrival_gaps(m, demos.starts, demos.dt)
        results[f"coupling={name}"] = res
        rmse, ang_err, pos_err = path_accuracy(m, demos, res)
        _, _, far_gaps = arrival_gaps(m, others, demos.dt)
        shown = " ".join(f"({a:.2f}, {b:.2f})" for a, b in arrivals)
        print(f"coupling={name}: rate {m.stability_certificate().rate:.4f} 1/s, arrival "
              f"(position, orientation) s = {shown}; gap max {gaps.max():.3f}, mean "
              f"{gaps.mean():.3f}; angular-velocity RMSE {rmse:.4f} rad/s; orientation "
              f"error at matched times mean {np.degrees(ang_err.mean()):.2f} deg, max "
              f"{np.degrees(ang_err.max()):.2f} deg; position error mean "
              f"{1000 * pos_err.mean():.1f} mm; {n_random} random starts: gap max "
              f"{far_gaps.max():.3f}, mean {far_gaps.mean():.3f} "
              f"({time.process_time() - t0:.1f} s CPU)")
    if figure is not None:
        shown = {k: results[k] for k in ("coupling=time", "coupling=none")}
        fig = plot_pose_errors(shown, demos, position_tol=model.position_tol,
                               angle_tol=model.angle_tol, unit=unit,
                               title=f"{demos.name}: rollouts from the demo starts")
        figure.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(figure, dpi=90)
        print(f"wrote {figure}")


def power_section(model: PoseDS, demos, powers: list[float]) -> None:
    """The calibration weight's exponent p (``stableds.ds.pose.CLOCK_WEIGHT_POWER``)."""
    default = pose_module.CLOCK_WEIGHT_POWER
    try:
        for p in powers:
            pose_module.CLOCK_WEIGHT_POWER = p
            m = PoseDS.from_dict(model.to_dict())  # reads the exponent on load
            res, _, gaps = arrival_gaps(m, demos.starts, demos.dt)
            rmse, ang_err, _ = path_accuracy(m, demos, res)
            print(f"power p={p:g}: gap max {gaps.max():.3f}, mean {gaps.mean():.3f}; "
                  f"angular-velocity RMSE {rmse:.4f} rad/s; orientation error at matched times "
                  f"mean {np.degrees(ang_err.mean()):.2f} deg")
    finally:
        pose_module.CLOCK_WEIGHT_POWER = default


def _accuracy_line(model: PoseDS, demos, far: bool = False) -> str:
    """Gap, ω RMSE and orientation error at matched times for "time" and "none"."""
    out = []
    others = random_starts(model, 20) if far else None
    for name in ("time", "none"):
        m = coupling_variants(model)[name]
        res, _, gaps = arrival_gaps(m, demos.starts, demos.dt)
        rmse, ang_err, _ = path_accuracy(m, demos, res)
        text = (f"{name}: gap {gaps.max():.3f}, ω RMSE {rmse:.4f}, orientation error "
                f"{np.degrees(ang_err.mean()):.2f} deg")
        if far:
            text += f", far starts gap max {arrival_gaps(m, others, demos.dt)[2].max():.3f}"
        out.append(text)
    return "; ".join(out)


def part_settings_section(demos) -> None:
    """Which part's off-data field / temperature moves the orientation accuracy."""
    for part in ("orientation", "position"):
        for off_data in ("contract", "mixture"):
            for tau in ("auto", 1.0):
                learner = LPVDS(constraint="qlf" if part == "orientation" else "pqlf",
                                off_data=off_data, temperature=tau)
                model = PoseDS(**{f"{part}_learner": learner}).fit(demos)
                taus = (model.position_.temperature_,
                        model.orientation_.learner_.temperature_)
                print(f"{part} part off_data={off_data} temperature={tau} (learned τ "
                      f"position {taus[0]:.3g}, orientation {taus[1]:.3g}): "
                      f"{_accuracy_line(model, demos)}")


def tube_width_section(demos, widths: list[float]) -> None:
    """Both parts' off-data tube width (``stableds.ds.base.OFF_DATA_WIDTH``, read per fit)."""
    default = ds_base.OFF_DATA_WIDTH
    try:
        for width in widths:
            ds_base.OFF_DATA_WIDTH = width  # read by every fit (ds.base.support_widths)
            model = PoseDS(orientation_learner=LPVDS(constraint="qlf", temperature=1.0))
            model.fit(demos)
            print(f"orientation tube width {width:g} "
                  f"({len(model.orientation_.learner_.off_data_points_)} support points): "
                  f"{_accuracy_line(model, demos, far=True)}")
    finally:
        ds_base.OFF_DATA_WIDTH = default


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fixed K=3 learners (fast fit)")
    parser.add_argument("--coupling-only", action="store_true",
                        help="skip the real-time figures; only the coupling section")
    parser.add_argument("--data", nargs="+", default=list(DATASETS), metavar="SPEC",
                        help="pose datasets (default: %(default)s)")
    parser.add_argument("--powers", nargs="*", type=float, default=[], metavar="P",
                        help="also measure the calibration weight with these exponents")
    parser.add_argument("--part-settings", action="store_true",
                        help="also refit with each part's off_data / temperature varied")
    parser.add_argument("--tube-widths", nargs="*", type=float, default=[], metavar="W",
                        help="also refit the orientation part with these off-data widths")
    parser.add_argument("--figures", default=str(Path(__file__).parent / "pose"),
                        metavar="DIR", help="folder of the coupling figures ('' for none)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    for k, spec in enumerate(args.data):
        demos = load_data(spec, kind="pose")
        model = fit(demos, args.quick)
        if k == 0 and not args.coupling_only:
            real_time_section(model, demos)
        figure = (Path(args.figures) / f"coupling_{spec.partition(':')[2] or spec}.png"
                  if args.figures else None)
        coupling_section(model, demos, figure, length_unit(spec))
        if args.powers:
            power_section(model, demos, args.powers)
        if args.part_settings:
            part_settings_section(demos)
        if args.tube_widths:
            tube_width_section(demos, args.tube_widths)


def fit(demos, quick: bool) -> PoseDS:
    if quick:
        model = PoseDS(position_learner=LPVDS(constraint="pqlf", n_components=3),
                       orientation_learner=LPVDS(constraint="qlf", n_components=3))
    else:
        model = PoseDS()
    t0, c0 = time.perf_counter(), time.process_time()
    model.fit(demos)
    print(f"fit PoseDS({'K=3' if quick else 'defaults'}) on {demos.name} "
          f"({demos.n_demos} demos, {demos.n_samples} samples, dt {demos.dt:.4g} s): "
          f"{time.perf_counter() - t0:.2f} s wall, {time.process_time() - c0:.2f} s CPU; "
          f"K_position={model.position_.n_components_}, "
          f"K_orientation={model.orientation_.learner_.n_components_}; "
          f"certificate holds: {model.stability_certificate().holds}")
    return model


def real_time_section(model: PoseDS, demos) -> None:
    x = demos.starts[0].copy()
    runs = timeit.repeat(lambda: model.predict(x), number=200, repeat=200)
    long = timeit.timeit(lambda: model.predict(x), number=20000)
    print(f"one pose predict (7,) -> (6,): min {min(runs) / 200 * 1e6:.1f} µs, "
          f"mean over 20000 calls {long / 20000 * 1e6:.1f} µs (target <= 50 µs)")
    X = np.repeat(demos.starts, 100, axis=0)
    batch = min(timeit.repeat(lambda: model.predict(X), number=20, repeat=10)) / 20
    print(f"batch predict ({len(X)}, 7): {batch * 1e3:.2f} ms "
          f"({batch / len(X) * 1e6:.2f} µs per pose)")

    space = model.state_space()
    dt, steps = 1e-3, 10_000
    state = x[None, :].copy()
    t0 = time.perf_counter()
    for _ in range(steps):
        v = model.predict(state[0])
        state = space.retract(state, v[None, :], dt)
    wall = time.perf_counter() - t0
    print(f"1 kHz control loop, {steps} steps (10 s simulated): {wall:.3f} s wall "
          f"({'faster' if wall < steps * dt else 'SLOWER'} than real time, "
          f"{wall / steps * 1e6:.1f} µs per step)")
    for method in ("euler", "rk4"):
        t0 = time.perf_counter()
        # tol far below reach so that all 10⁴ steps are integrated
        res = rollout(model, x, dt=dt, max_steps=steps, method=method, tol=1e-300)
        wall = time.perf_counter() - t0
        n = len(res.times[0]) - 1
        print(f"rollout {method}, 1 start, {n} steps of 1 ms ({n * dt:g} s simulated): "
              f"{wall:.3f} s wall, {wall / n * 1e6:.1f} µs per step (status "
              f"{res.status[0].value})")

    res = rollout(model, demos.starts, dt=0.01, max_steps=3000, tol=model.position_tol)
    reach = pose_time_to_tolerance(res, position_tol=model.position_tol,
                                   angle_tol=model.angle_tol)
    print(f"demo starts: {int(res.converged.sum())}/{res.n_starts} converged "
          f"(position <= {model.position_tol} and angle <= {model.angle_tol} rad); time to "
          f"both tolerances {np.round(reach, 2).tolist()} s")
    rng = np.random.default_rng(7)
    q0 = quat.normalize(rng.normal(size=(20, 4)))
    p0 = model.attractor_[:3] + rng.uniform(-0.5, 0.5, size=(20, 3))
    res = rollout(model, np.hstack([p0, q0]), dt=0.01, max_steps=3000, tol=model.position_tol)
    angles = np.rad2deg(quat.angle(q0, model.attractor_[3:]))
    print(f"random starts (initial angles {angles.min():.0f}-{angles.max():.0f} deg): "
          f"{int(res.converged.sum())}/{res.n_starts} converged")


if __name__ == "__main__":
    main()
