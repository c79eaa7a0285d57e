"""Greedy evaluation: success rate and reward per step (coverage, formation), the soccer cross-play table."""

from __future__ import annotations

import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from swarm_mjx import wrappers


def greedy_policy(network, params):
    """``policy(obs, key) -> (actions [..., N], comm_graph [..., N, N])`` for ``render.rollout``."""

    def policy(obs, key):
        del key
        batch_dims = obs.self.ndim - 2
        fn = lambda o: network.apply(params, o)  # noqa: E731
        for _ in range(batch_dims):
            fn = jax.vmap(fn)
        logits, _, aux = fn(obs)
        return jnp.argmax(logits, axis=-1).astype(jnp.int32), aux["comm_graph"]

    return policy


def _episodes(env, act, key, num_episodes: int):
    """Run ``num_episodes`` envs, one episode each (no auto-reset), with ``act(obs, key) -> actions``.

    Returns per-step records [T, E] of reward mean over agents (red's side in soccer), alive mask and
    metrics, plus the stacked attention where ``act`` returns one.
    """
    batched = wrappers.batch(env, num_episodes, auto_reset=False)
    first = np.asarray(env.team) == 0

    def one(carry, k):
        state, alive = carry
        out = act(state.obs, k)
        actions, attention = out if isinstance(out, tuple) else (out, None)
        nxt = batched.step(state, actions)
        rec = {
            "reward": nxt.reward[:, first].mean(-1),
            "alive": alive,
            "metrics": nxt.metrics,
            "attention": attention,
            "pos": state.obs.self[..., :2],
        }
        return (nxt, alive & ~(nxt.terminated | nxt.truncated)), rec

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        state = batched.reset(k0)
        alive = jnp.ones(num_episodes, bool)
        return jax.lax.scan(one, (state, alive), jax.random.split(k1, env.config.episode_length))[1]

    return jax.device_get(run(key))


def evaluate(env, network, params, key, num_episodes: int = 64) -> dict[str, Any]:
    """Greedy evaluation over ``num_episodes`` episodes.

    Returns ``success_rate`` (coverage, formation), ``goal_red`` / ``goal_blue`` / ``draw`` rates (soccer,
    one network playing both sides), ``reward_per_step`` (mean over the steps each episode lived),
    ``episode_length``, ``attention``: the mean communication graph [N, N] of episode 0, and ``final_pos``
    [N, 2]: that episode's last agent positions (to group agents in plots).
    """
    rec = _episodes(env, greedy_policy(network, params), key, num_episodes)
    alive = rec["alive"].astype(np.float64)  # [T, E]
    ended = lambda k: (rec["metrics"][k] * alive).max(0)  # noqa: E731  [E] did it happen while alive
    out: dict[str, Any] = {
        "episodes": num_episodes,
        "reward_per_step": float((rec["reward"] * alive).sum() / alive.sum()),
        "episode_length": float(alive.sum(0).mean()),
    }
    if "success" in rec["metrics"]:
        out["success_rate"] = float(ended("success").mean())
    if "goal_red" in rec["metrics"]:
        red, blue = ended("goal_red"), ended("goal_blue")
        out.update(goal_red=float(red.mean()), goal_blue=float(blue.mean()), draw=float((1 - red - blue).mean()))
    att, live0 = rec["attention"][:, 0], rec["alive"][:, 0]
    out["attention"] = att[live0].mean(0)  # [N, N], episode 0
    out["final_pos"] = rec["pos"][int(live0.sum()) - 1, 0]  # [N, 2], for grouping agents in plots
    return out


def play_match(env, red, blue, key, episodes: int = 50) -> tuple[int, int, int]:
    """Soccer: red agents act with ``red = (network, params)``, blue with ``blue``; greedy.

    Returns (red wins, blue wins, draws) over ``episodes`` episodes.
    """
    is_red = jnp.asarray(np.asarray(env.team) == 0)
    p_red, p_blue = greedy_policy(*red), greedy_policy(*blue)

    def act(obs, k):
        a_red, _ = p_red(obs, k)
        a_blue, _ = p_blue(obs, k)
        return jnp.where(is_red, a_red, a_blue)

    rec = _episodes(env, act, key, episodes)
    alive = rec["alive"]
    red_w = int((rec["metrics"]["goal_red"] * alive).max(0).sum())
    blue_w = int((rec["metrics"]["goal_blue"] * alive).max(0).sum())
    return red_w, blue_w, episodes - red_w - blue_w


def cross_play(env, teams: dict[str, tuple], key, episodes: int = 50) -> dict[str, Any]:
    """The paper's tournament: every (red algorithm, blue algorithm) pair, ``episodes`` episodes each.

    ``teams`` maps a name to ``(network, params)``. Returns ``table[red][blue] = (red wins, blue wins,
    draws)`` and per algorithm ``win_red`` (its red team's wins against the others' blue teams),
    ``win_blue`` and ``overall`` = its wins minus its losses against the other algorithms, diagonal
    excluded (this reproduces the paper's overall scores 26, -6, -20 from its table).
    """
    names = list(teams)
    table: dict[str, dict[str, tuple[int, int, int]]] = {r: {} for r in names}
    for (r, b), k in zip(itertools.product(names, names), jax.random.split(key, len(names) ** 2), strict=True):
        table[r][b] = play_match(env, teams[r], teams[b], k, episodes)
    return {"table": table, "scores": scores_from_table(table), "episodes": episodes}


def scores_from_table(table: dict[str, dict[str, tuple[int, int, int]]]) -> dict[str, dict[str, int]]:
    """win_red, win_blue and overall per algorithm from a cross-play table, as the paper scores it.

    ``table[red][blue] = (red wins, blue wins, draws)``. Against the other algorithms only (diagonal
    excluded): ``win_red`` is the algorithm's net wins playing red (its wins minus its losses, summed over
    the blue opponents), ``win_blue`` the same playing blue, ``overall = win_red + win_blue`` (paper,
    Table II: sparse-Att 41 - 15 = 26).
    """
    out = {}
    for a in table:
        others = [o for o in table if o != a]
        win_red = sum(table[a][o][0] - table[a][o][1] for o in others)
        win_blue = sum(table[o][a][1] - table[o][a][0] for o in others)
        out[a] = {"win_red": win_red, "win_blue": win_blue, "overall": win_red + win_blue}
    return out


def table_markdown(result: dict[str, Any]) -> str:
    """The cross-play result in the paper's layout: rows red, columns blue, then the scores."""
    table, scores = result["table"], result["scores"]
    names = list(table)
    lines = ["| red \\ blue | " + " | ".join(names) + " | win_red |", "|---" * (len(names) + 2) + "|"]
    for r in names:
        cells = " | ".join("({}, {}, {})".format(*table[r][b]) for b in names)
        lines.append(f"| {r} | {cells} | {scores[r]['win_red']} |")
    lines.append("| win_blue | " + " | ".join(str(scores[b]["win_blue"]) for b in names) + " | |")
    lines.append("")
    lines.append("| algorithm | overall |")
    lines.append("|---|---|")
    lines += [f"| {a} | {scores[a]['overall']} |" for a in names]
    return "\n".join(lines) + "\n"
