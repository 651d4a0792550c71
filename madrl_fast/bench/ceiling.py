"""What the training loop could reach if only its unavoidable arithmetic cost anything:
``python -m madrl_fast.bench train --ceiling``.

The whole-loop numbers of ``bench train`` say how fast the loop is; these say how fast it can
be on this machine with this policy, which is what decides whether a throughput target is a
matter of code or of hardware.  Measured on the run's own env, learner and policy:

* **sampling**: one step's policy forward and action draw alone (``actor.act`` on the env's real
  observations, the same call the runner makes, no buffers, no hooks), one env step alone
  (``env.step`` with those actions), and the two together, the rate sampling tends to when
  everything else it does is free;
* **the PS-TRPO update** (shared and centralized schemes, feed-forward policies): one
  no-grad policy forward over a whole iteration's batch (the unit every pass is made of) and
  one Fisher-vector product of each kind (``autograd`` double backprop, the default, and
  ``gauss_newton``) on that batch, without their one-off setup.  Conjugate gradient makes
  ``cg_iters`` products (``autograd`` one more for sᵀFs), so ``cg_iters`` products alone bound
  the update from below; the loop's ceiling divides the batch by that floor plus the sampling
  ceiling's time for the batch.

Observations for the update's batch are the env's real first observations, tiled; the cost of
these dense layers does not depend on the values.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from madrl_fast.bench.measure import timed_calls

FVP_KINDS = ("autograd", "gauss_newton")


def _seconds_per_call(call: Callable[[], Any], min_seconds: float) -> float:
    """The mean wall seconds of ``call`` over at least 3 calls and ``min_seconds``, after one
    untimed call."""
    calls, elapsed = timed_calls(call, min_seconds, warmup=1, min_calls=3)
    return elapsed / calls


def measure_ceiling(
    args: Any, num_envs: int | None = None, min_seconds: float = 1.0
) -> dict[str, Any]:
    """The ceilings of ``bench train``'s ``args`` (its algo, env, learner fields, threads) at
    ``num_envs`` envs (None: the run's default); every rate in agent-steps/s."""
    import torch

    from madrl_fast.bench.train import run_config
    from madrl_fast.runner.loop import default_learner_config, prepare

    if args.algo not in ("trpo", "a3c"):
        raise ValueError(
            f"--ceiling: measures on-policy learners' stochastic actors (trpo, a3c), got "
            f"--algo {args.algo}"
        )
    learner_config = dataclasses.replace(
        default_learner_config(args.algo), **dict(args.learner_options)
    )
    threads = torch.get_num_threads()  # prepare() sets the run's; Session.run() would restore
    with tempfile.TemporaryDirectory(prefix="bench-ceiling-") as tmp:
        run = run_config(args, Path(tmp) / "run", num_envs)
        session = prepare(run, learner_config)
        env, learner = session.env, session.learner
        try:
            actor = learner.actor("stochastic")
            obs, _ = env.reset(seed=args.seed)
            rows = env.num_envs * env.num_agents  # agent-steps per env step
            act_s = _seconds_per_call(lambda: actor.act(obs), min_seconds)
            actions = actor.act(obs)[0]
            env_s = _seconds_per_call(lambda: env.step(actions), min_seconds)
            result: dict[str, Any] = {
                "algo": args.algo,
                "env": args.env,
                "num_envs": env.num_envs,
                "agents": env.num_agents,
                "forward_and_draw_agent_steps_per_s": rows / act_s,
                "env_step_agent_steps_per_s": rows / env_s,
                "sampling_ceiling_agent_steps_per_s": rows / (act_s + env_s),
            }
            if args.algo == "trpo":
                result["update"] = _update_floor(learner, obs, env.num_envs, min_seconds)
                floor = result["update"].get("cg_floor_s")
                if floor is not None:
                    batch = result["update"]["batch_agent_steps"]
                    sampling_s = batch / result["sampling_ceiling_agent_steps_per_s"]
                    result["loop_ceiling_agent_steps_per_s"] = batch / (sampling_s + floor)
        finally:
            torch.set_num_threads(threads)
            env.close()
    return result


def _update_floor(learner: Any, obs: Any, num_envs: int, min_seconds: float) -> dict[str, Any]:
    """PS-TRPO: a no-grad forward and one Fisher-vector product of each kind over a whole
    iteration's batch; the conjugate gradient's floor with the learner's product."""
    import torch
    from torch.distributions import Independent

    from madrl_fast.algos.trpo_step import make_fisher_vector_product

    config, policy = learner.config, learner.policy
    if policy.recurrent or config.scheme == "concurrent":
        return {
            "skipped": f"the update's floor is measured for feed-forward shared and centralized "
            f"policies, not {config.policy!r} with scheme {config.scheme!r}"
        }
    steps = learner.steps_per_iteration(num_envs)
    tiled = torch.from_numpy(obs).repeat(steps, *(1,) * (obs.ndim - 1))  # (steps * E, A, ...)

    def dist_fn(net: Any, batch: Any) -> Any:
        dist = net(batch)
        return Independent(dist, 1) if config.scheme == "centralized" else dist

    with torch.no_grad():
        forward_s = _seconds_per_call(lambda: policy(tiled), min_seconds)
    params = [p for p in policy.parameters() if p.requires_grad]
    probe = torch.randn(sum(p.numel() for p in params))
    products: dict[str, float] = {}
    for kind in FVP_KINDS:
        step_config = dataclasses.replace(learner.step_config, fvp=kind, fvp_subsample=1.0)
        fvp = make_fisher_vector_product(policy, dist_fn, tiled, step_config)
        products[kind] = _seconds_per_call(lambda fvp=fvp: fvp(probe), min_seconds)
        del fvp
    cg_iters = learner.step_config.cg_iters
    kind = learner.step_config.fvp
    result: dict[str, Any] = {
        "batch_agent_steps": tiled.shape[0] * tiled.shape[1],
        "forward_s": forward_s,
        "fvp_s": products,
        "fvp_in_forwards": {k: v / forward_s for k, v in products.items()},
        "cg_iters": cg_iters,
        "fvp": kind,
    }
    if kind in products:
        result["cg_floor_s"] = cg_iters * products[kind]
    return result


def format_ceiling(label: str, c: dict[str, Any]) -> list[str]:
    """The report lines of one ``measure_ceiling`` result."""

    def rate(x: float) -> str:
        return f"{x / 1e3:,.1f} k" if x < 1e6 else f"{x / 1e6:,.2f} M"

    lines = [
        f"ceiling{label} ({c['num_envs']} envs x {c['agents']} agents per step): policy forward "
        f"+ draw alone {rate(c['forward_and_draw_agent_steps_per_s'])}, env step alone "
        f"{rate(c['env_step_agent_steps_per_s'])}, both (sampling with nothing else) "
        f"{rate(c['sampling_ceiling_agent_steps_per_s'])} agent-steps/s"
    ]
    update = c.get("update")
    if update is None:
        return lines
    if "skipped" in update:
        return [*lines, f"    update floor: skipped: {update['skipped']}"]
    products = ", ".join(
        f"{k} {1e3 * s:.1f} ms ({update['fvp_in_forwards'][k]:.2f} forwards)"
        for k, s in update["fvp_s"].items()
    )
    lines.append(
        f"    update over {update['batch_agent_steps']:,} agent-steps: no-grad forward "
        f"{1e3 * update['forward_s']:.1f} ms; one Fisher-vector product: {products}"
    )
    if "cg_floor_s" in update:
        lines.append(
            f"    conjugate gradient floor ({update['cg_iters']} {update['fvp']} products) "
            f"{1e3 * update['cg_floor_s']:.0f} ms; loop ceiling (sampling ceiling + that floor) "
            f"{rate(c['loop_ceiling_agent_steps_per_s'])} agent-steps/s"
        )
    return lines
