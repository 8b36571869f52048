"""Shared by ``evaluate`` and ``bench``: run episodes in parallel, write CSV, tables, plots."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import click
import numpy as np
from tabulate import tabulate
from tqdm import tqdm

from impulsive_gym.agents.evaluation import (
    EpisodeResult,
    check_episode,
    run_episode,
    summarize,
    write_json,
)


def episode_options(f):
    """The options ``evaluate`` and ``bench`` share: seeds, episodes, workers, refinement."""
    options = [
        click.option(
            "--seeds",
            default="0-4",
            show_default=True,
            help="Seeds, e.g. 0-4 or 1,5,9 (one episode each, more with --episodes).",
        ),
        click.option(
            "--episodes",
            type=click.IntRange(min=1),
            default=1,
            show_default=True,
            help="Episodes per seed (the first uses the seed itself).",
        ),
        click.option(
            "--workers",
            type=click.IntRange(min=1),
            default=None,
            help="Worker processes (default: every core).",
        ),
        click.option(
            "--no-refine",
            is_flag=True,
            help="Skip stage 2 and the naive fit (stage 1 only, much faster).",
        ),
        click.option(
            "--backend",
            type=click.Choice(BACKENDS),
            default="local",
            show_default=True,
            help="local: worker processes here; ray: one Ray task per episode (needs the "
            "'ray' extra; the same results for the same seeds).",
        ),
        click.option(
            "--address",
            default=None,
            help="With --backend ray: the cluster to join (e.g. ray://HEAD:10001 or "
            "auto); default: a local Ray instance with --workers CPUs.",
        ),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def parse_seeds(text: str) -> list[int]:
    """``"0-4"``, ``"1,5,9"`` or a mix (``"0-2,7"``) as a list of seeds."""
    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        lo, sep, hi = part.partition("-")
        try:
            if sep and lo:
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise click.BadParameter(
                f"expected seeds like 0-4 or 1,5,9 (non-negative), actual value: {text!r}",
                param_hint="--seeds",
            ) from None
    if not seeds or min(seeds) < 0:
        raise click.BadParameter(
            f"expected seeds like 0-4 or 1,5,9 (non-negative), actual value: {text!r}",
            param_hint="--seeds",
        )
    return seeds


def episode_seed(seed: int, episode: int) -> int:
    """Seed of episode ``episode`` (0, 1, ...) of a seed: the seed itself for the first."""
    if episode == 0:
        return seed
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def check(
    tasks: Sequence[dict[str, Any]], backend: str = "local", address: str | None = None
) -> None:
    """Refuse a batch before any episode runs if one of its tasks, or its backend, is bad."""
    if address is not None and backend != "ray":
        raise click.BadParameter("--address needs --backend ray", param_hint="--address")
    for task in tasks:
        try:
            check_episode(**task)
        except ValueError as exc:
            raise click.UsageError(
                f"{exc} (episode {task['env_id']} / {task['policy']} / seed {task['seed']})"
            ) from None


def _run(task: dict[str, Any]) -> EpisodeResult:
    return run_episode(**task)


_LIMITS: list = []  # keeps a worker's thread-pool limits alive


def one_thread_per_worker() -> None:
    """One BLAS/OpenMP thread in this process (a worker of the local backend).

    An episode's linear algebra is on small matrices: every worker running a pool of
    BLAS threads on 2 cores made a 40-episode sweep 3.2x slower (36.5 s against 11.5 s,
    measured); Ray's workers get one thread by default.
    """
    from threadpoolctl import threadpool_limits

    _LIMITS.append(threadpool_limits(limits=1))


BACKENDS = ("local", "ray")


def run_all(
    tasks: Sequence[dict[str, Any]],
    workers: int,
    desc: str,
    backend: str = "local",
    address: str | None = None,
) -> list[EpisodeResult]:
    """Run ``run_episode(**task)`` for each task, in order, with a progress bar on stderr.

    Args:
        tasks: Keyword arguments of each episode.
        workers: Worker processes (``local``), or the CPUs of a local Ray instance.
        desc: Label of the progress bar.
        backend: ``"local"`` (a process pool here) or ``"ray"`` (one Ray task an
            episode, :func:`run_on_ray`).
        address: The Ray cluster to join (``ray`` only; None: a local instance).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, actual value: {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError(f"address needs backend='ray', actual backend: {backend!r}")
    bar = tqdm(total=len(tasks), desc=desc, unit="episode", mininterval=0.5, dynamic_ncols=True)
    if backend == "ray":
        try:
            return run_on_ray(tasks, workers, address, bar.update)
        finally:
            bar.close()
    workers = max(1, min(workers, len(tasks)))
    results: list[EpisodeResult] = []
    try:
        if workers == 1:
            from threadpoolctl import threadpool_limits

            with threadpool_limits(limits=1):
                for task in tasks:
                    results.append(_run(task))
                    bar.update()
        else:
            with ProcessPoolExecutor(workers, initializer=one_thread_per_worker) as pool:
                for res in pool.map(_run, tasks, chunksize=1):
                    results.append(res)
                    bar.update()
    finally:
        bar.close()
    return results


def run_on_ray(
    tasks: Sequence[dict[str, Any]],
    cpus: int,
    address: str | None = None,
    progress: Any = None,
) -> list[EpisodeResult]:
    """Each episode as a Ray task (1 CPU each), the results in the order of ``tasks``.

    Joins the running Ray instance if this process has one; otherwise starts a local
    one with ``cpus`` CPUs, or connects to ``address``, and shuts it down afterwards.
    Every episode is a pure function of its task (its seed included), so the results
    equal the local backend's. On a cluster, each node needs ``impulsive-gym``
    installed (the same version); the tasks import it there.
    """
    from impulsive_gym.agents.rllib import ray_session
    from impulsive_gym.agents.training import TrainingError

    try:
        with ray_session(cpus, address) as ray:
            remote = ray.remote(num_cpus=1)(_run)
            refs = [remote.remote(task) for task in tasks]
            results = []
            for ref in refs:
                results.append(ray.get(ref))
                if progress is not None:
                    progress()
            return results
    except TrainingError as exc:  # Ray missing
        raise click.UsageError(f"--backend ray: {exc}") from None


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rows with possibly different keys as one CSV (the union of the keys, in order)."""
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(v) for k, v in row.items()})


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)  # every digit: the same seed gives the same bytes
    return v


# ----------------------------------------------------------------------- tables

SHORT = {
    "impulsive/Thermostat-v0": "thermostat",
    "impulsive/BouncingBall-v0": "bouncing ball",
    "impulsive/RockingBlock-v0": "rocking block",
    "impulsive/FrictionPendulum-v0": "friction pendulum",
}


def _pct(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    if x == 0:
        return "0 %"
    if x < 1e-4:
        return f"{100 * x:.0e} %"
    return f"{100 * x:.2g} %" if x < 0.1 else f"{100 * x:.0f} %"


def _num(x: float, fmt: str = ".2g") -> str:
    return "-" if not math.isfinite(x) else format(x, fmt)


def best_policies(summary: Sequence[dict[str, Any]]) -> dict[str, str]:
    """Per env, the policy with the smallest median refined error at the highest noise.

    Ties and missing refined errors fall back to stage 1's error; a policy whose episodes
    never converge ranks last.
    """
    best: dict[str, tuple] = {}
    top_noise: dict[str, float] = {}
    for row in summary:
        top_noise[row["env_id"]] = max(top_noise.get(row["env_id"], -1.0), row["noise_std"])
    for row in summary:
        if row["noise_std"] != top_noise[row["env_id"]]:
            continue
        ref, s1 = row["error_refined"], row["error_stage1"]
        key = (
            ref if math.isfinite(ref) else math.inf,
            s1 if math.isfinite(s1) else math.inf,
        )
        if row["env_id"] not in best or key < best[row["env_id"]][0]:
            best[row["env_id"]] = (key, row["policy"])
    return {env: pol for env, (key, pol) in best.items() if math.isfinite(key[0])}


def table(summary: Sequence[dict[str, Any]], fmt: str = "simple") -> str:
    """The summary as one table (``fmt``: a tabulate format, e.g. ``"github"``)."""
    best = best_policies(summary)
    rows = []
    for r in summary:
        mark = " *" if best.get(r["env_id"]) == r["policy"] else ""
        rows.append(
            [
                SHORT.get(r["env_id"], r["env_id"]),
                r["policy"] + mark,
                _num(r["noise_std"], "g"),
                _num(r["input_rms"], ".3g"),
                _pct(r["error_stage1"]),
                _pct(r["error_refined"]),
                _pct(r["error_naive"]),
                f"{100 * r['frac_identifiable']:.0f} %",
                _num(r["time_to_2pct"], ".3g"),
                f"{r['converged']}/{r['episodes']}",
                _pct(r["recall"]) if math.isfinite(r["recall"]) else "-",
                _num(r["false_alarms"], "g"),
                _num(r["timing_median"], ".2f"),
            ]
        )
    headers = [
        "plant",
        "policy",
        "noise std",
        "input RMS",
        "stage 1",
        "refined",
        "naive",
        "identifiable",
        "t to 2 % [s]",
        "within 2 %",
        "recall",
        "false al.",
        "timing [dt]",
    ]
    return tabulate(rows, headers=headers, tablefmt=fmt, disable_numparse=True)


LEGEND = (
    "Medians over the episodes of each row. stage 1 / refined / naive: final relative "
    "error (worst parameter) of the online annihilation estimate, of the stage-2 refit "
    "and of the fit that ignores the impulses ('-': no estimate, the plant was never "
    "identifiable). identifiable: time share with the indicator on. t to 2 %: when the "
    "online estimate entered 2 % for good; within 2 %: episodes where it did. recall, "
    "false al., timing: online switch detection against the true instants. * marks each "
    "plant's best policy (smallest refined error at the higher noise)."
)


# ----------------------------------------------------------------------- plots


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_estimates(results: Sequence[EpisodeResult], path: Path, title: str) -> None:
    """The online estimate vs time (first episode of each policy) with the true value."""
    plt = _plt()
    names = list(results[0].trace)
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 2.6 * len(names)), squeeze=False)
    seen: set[str] = set()
    for r in results:
        if r.policy in seen:
            continue
        seen.add(r.policy)
        for ax, name in zip(axes[:, 0], names, strict=True):
            ax.plot(r.t, r.trace[name], lw=1.2, label=r.policy)
    for ax, name in zip(axes[:, 0], names, strict=True):
        true = results[0].truth[name]
        ax.axhline(true, color="k", ls="--", lw=1, label="true")
        ax.set_ylim(true - abs(true), true + abs(true))
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_switches(results: Sequence[EpisodeResult], path: Path, title: str) -> None:
    """True and detected switch instants, one row per policy (its first episode)."""
    plt = _plt()
    firsts: dict[str, EpisodeResult] = {}
    for r in results:
        firsts.setdefault(r.policy, r)
    fig, ax = plt.subplots(figsize=(7, 0.6 * len(firsts) + 1.4))
    for i, r in enumerate(firsts.values()):
        ax.vlines(r.true_switches, i - 0.35, i + 0.35, color="k", lw=1.5)
        ax.plot(r.detected, np.full(len(r.detected), i), "o", ms=4, mfc="none", color="C1")
    ax.set_yticks(range(len(firsts)), list(firsts))
    ax.set_xlabel("t [s]  (bars: true instants, circles: detected online)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_policies(summary: Sequence[dict[str, Any]], path: Path) -> None:
    """Bar chart: median final error of each policy (stage 1, refined), per env and noise."""
    plt = _plt()
    envs = list(dict.fromkeys(r["env_id"] for r in summary))
    fig, axes = plt.subplots(1, len(envs), figsize=(3.6 * len(envs), 3.4), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        rows = [r for r in summary if r["env_id"] == env]
        labels = [f"{r['policy']}\n{r['noise_std']:g}" for r in rows]
        x = np.arange(len(rows))
        for k, (key, label) in enumerate(
            (("error_stage1", "stage 1"), ("error_refined", "refined"))
        ):
            vals = [r[key] if math.isfinite(r[key]) else np.nan for r in rows]
            ax.bar(x + (k - 0.5) * 0.4, vals, 0.4, label=label)
        ax.set_yscale("log")
        ax.set_xticks(x, labels, fontsize=7, rotation=90)
        ax.set_title(SHORT.get(env, env), fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("median final relative error")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_outputs(results: Sequence[EpisodeResult], out: Path, noise_for_plots: float | None):
    """Write ``episodes.csv``, ``summary.{csv,json,md}`` and the plots; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(results)
    write_csv(out / "episodes.csv", [r.row() for r in results])
    write_csv(out / "summary.csv", summary)
    best = best_policies(summary)
    write_json(out / "summary.json", {"summary": summary, "best_policy": best})
    (out / "summary.md").write_text(table(summary, "github") + "\n\n" + LEGEND + "\n")
    files = ["episodes.csv", "summary.csv", "summary.json", "summary.md", "policies.png"]
    plot_policies(summary, out / "policies.png")
    for env in dict.fromkeys(r.env_id for r in results):
        rs = [r for r in results if r.env_id == env]
        levels = sorted({r.noise_std for r in rs})
        level = levels[-1] if noise_for_plots is None else noise_for_plots
        rs = [r for r in rs if r.noise_std == level] or rs
        stem = SHORT.get(env, env).replace(" ", "_")
        title = f"{env}, noise std {level:g}"
        plot_estimates(rs, out / f"estimates_{stem}.png", title)
        plot_switches(rs, out / f"switches_{stem}.png", title)
        files += [f"estimates_{stem}.png", f"switches_{stem}.png"]
    return summary, files
