"""Greedy evaluation: the scene's outcome rates and reward per step, and the cross-play table of a team game."""

from __future__ import annotations

import functools
import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from swarm_mjx import acting


def _team0(env, roll: dict) -> dict[str, Any]:
    """``acting.records``' per-step records [T, E, ...] with the reward reduced to team 0's mean (soccer's
    rewards are zero-sum): reward, alive mask, metrics, the attention where the policy returns one, qpos, mocap_pos."""
    keep = ("alive", "metrics", "attention", "qpos", "mocap_pos")
    return {"reward": roll["reward"][..., env.first_team].mean(-1), **{k: roll[k] for k in keep}}


def _scores(env, rec: dict) -> dict[str, Any]:
    """Reward per step, episode length and the outcome rates of ``_team0``'s records (host or traced arrays)."""
    alive = rec["alive"] * 1.0  # [T, E]
    out = {"reward_per_step": (rec["reward"] * alive).sum() / alive.sum(), "episode_length": alive.sum(0).mean()}
    ended = {name: _ended(rec, metric) for metric, name in env.outcomes.items()}
    out.update({name: e.mean() for name, e in ended.items()})
    if env.no_outcome is not None:
        out[env.no_outcome] = (1 - sum(ended.values())).mean()
    return out


def make_periodic(env, network, num_episodes: int = 30, sampled: bool = False):
    """``scores(params, keys) -> {name: [S]}``: ``evaluate``'s rates and reward per step for S seeds' params
    (leading axis S) at once, ``num_episodes`` greedy episodes each, as one jitted batched rollout (compiled
    once, so evaluating every few hundred training episodes stays cheap). ``sampled``: the actions are drawn
    from the policy, as in training, instead of its argmax (not the paper's metric; a diagnostic)."""

    def one(params, key):
        act = acting.make_policy(network, params, sampled)
        rec = acting.records(env, act, key, env.config.episode_length, num_episodes, auto_reset=False)
        return _scores(env, _team0(env, rec))

    return jax.jit(jax.vmap(one))


def at_size(spec, n: int, network, params, seed: int, num_episodes: int = 64, sampled: bool = False) -> dict[str, Any]:
    """``make_periodic``'s scores (host arrays ``[S]``) of S seeds' ``params`` (leading axis S) in the env they
    were trained in (``spec``, the run's ``config.EnvSpec``: its scene, episode length and the push levels their
    logits are over) with ``n`` agents: a policy played without retraining at another team size (the network
    does not depend on n). The seeds' keys are split from ``seed`` alike for every policy, so policies compare on
    the same episodes. ``sampled``: as ``make_periodic``'s."""
    keys = jax.random.split(jax.random.PRNGKey(seed), len(jax.tree.leaves(params)[0]))
    env = spec.at_size(n).make()
    return jax.device_get(make_periodic(env, network, num_episodes, sampled)(params, keys))


def _policy_with_heads(network, params) -> acting.Policy:
    """The greedy policy, its attention ``(comm_graph [E, N, N], per-head weights and their mask of env 0 or
    None)``: the network's ``aux["agent_attention"]`` [L, R, H, N, N] (every hop, relation and head) and
    ``aux["agent_mask"]`` where it has them.
    Env 0's forward is run a second time for it, so the rollout keeps one env's weights, not E's."""
    greedy = acting.greedy_policy(network, params)

    def policy(obs, key):
        actions, graph = greedy(obs, key)
        _, _, aux = network.apply(params, jax.tree.map(lambda x: x[0], obs))
        heads = (aux["agent_attention"], aux["agent_mask"]) if "agent_attention" in aux else None
        return actions, (graph, heads)

    return policy


def _ended(rec: dict, metric: str) -> np.ndarray:
    """[E] 1.0 where ``metric`` (a 0/1 outcome) happened while the episode lived."""
    return (rec["metrics"][metric] * rec["alive"]).max(0)


def evaluate(env, network, params, key, num_episodes: int = 64) -> dict[str, Any]:
    """Greedy evaluation over ``num_episodes`` episodes.

    Returns each of the scene's ``outcomes`` as a rate under its evaluation name (coverage, formation:
    ``success_rate``; soccer, one network playing both sides: ``goal_red``, ``goal_blue`` and the
    scene's ``no_outcome``, ``draw``), ``reward_per_step`` (mean over the steps each episode lived),
    ``episode_length``, ``attention``: the mean communication graph [N, N] of episode 0,
    ``head_attention``: that episode's mean weights per hop, relation and head [L, R, H, N, N] (None for a
    network without them; ``attention`` is its last hop, mean over heads, summed over relations), and
    ``final``: that episode's last ``Snapshot`` in the world frame (to group agents in plots), and, for a
    network with per-head weights, ``blocks``: ``block_structure`` of episode 0's weights, step by step, in the
    scene's ``agent_groups`` at ``final`` (JSON-ready).
    """
    rec = jax.device_get(_evaluate_program(env, network, num_episodes)(params, key))
    out: dict[str, Any] = {"episodes": num_episodes, **{k: float(v) for k, v in _scores(env, rec).items()}}
    (graph, heads), live0 = rec["attention"], rec["alive"][:, 0]
    out["attention"] = graph[:, 0][live0].mean(0)  # [N, N], episode 0
    out["head_attention"] = None if heads is None else heads[0][live0].mean(0)  # [L, R, H, N, N]
    last = int(live0.sum()) - 1
    qpos, mocap = rec["qpos"][last, 0], rec["mocap_pos"][last, 0]
    out["final"] = jax.device_get(env.snapshot(qpos, np.zeros(env.mj_model.nv, qpos.dtype), mocap))
    if heads is not None:
        order, bounds = env.agent_groups(out["final"])
        out["blocks"] = block_structure(heads[0][live0], heads[1][live0], group_labels(order, bounds))
    return out


def group_labels(order: np.ndarray, bounds: list[int]) -> np.ndarray:
    """Each agent's group [N] (0, 1, ...) from ``agent_groups``' order and group boundaries."""
    labels = np.zeros(len(order), int)
    for k, (lo, hi) in enumerate(itertools.pairwise([0, *bounds, len(order)])):
        labels[np.asarray(order)[lo:hi]] = k
    return labels


def block_structure(weights: np.ndarray, mask: np.ndarray, groups: np.ndarray) -> dict[str, Any]:
    """How the attention splits between an agent's own group (team, formation sub-team) and the others.

    Args:
      weights: per-step weights ``[T, L, R, H, N, N]`` (steps, hops, relations, heads; row i attends to j).
      mask: bool, the allowed entries, broadcastable to ``weights`` (``aux["agent_mask"]`` per step).
      groups: each agent's group ``[N]`` (``group_labels``).

    Returns ``{"zeros": fraction of exact zeros among all allowed entries, "hops": [[per relation {"self": side,
    "within": side, "across": side}] per hop]}``: ``self`` the diagonal (where the adjacency allows it),
    ``within`` the other agents of the row's group, ``across`` the other groups; a side being ``{"entries":
    allowed entries a step and head, "mass": the weight a row gives that side (mean over steps, heads and rows
    having such entries), "mean_weight": per entry, "zeros": fraction of exact zeros}`` (values None for a side
    without entries, as the teammates' relation has none across teams). Each relation's row sums to 1, so in a
    team game with one relation per side the mass across is 1 by construction, and the zeros tell the blocks
    apart."""
    weights = np.asarray(weights, np.float64)
    mask = np.broadcast_to(np.asarray(mask, bool), weights.shape)
    same = np.asarray(groups)[:, None] == np.asarray(groups)[None, :]  # [N, N]
    own = np.eye(len(same), dtype=bool)
    _, num_hops, num_rel, num_heads, _, _ = weights.shape
    hops = []
    for hop in range(num_hops):
        relations = []
        for r in range(num_rel):
            w, allowed = weights[:, hop, r], mask[:, hop, r]  # [T, H, N, N]
            sides = {}
            for side, pick in (("self", own), ("within", same & ~own), ("across", ~same)):
                m = allowed & pick
                rows = m.any(-1)  # [T, H, N]
                if not rows.any():
                    sides[side] = {"entries": 0, "mass": None, "mean_weight": None, "zeros": None}
                    continue
                sides[side] = {
                    "entries": int(m.sum() / (m.shape[0] * num_heads)),
                    "mass": float(np.where(m, w, 0.0).sum(-1)[rows].mean()),
                    "mean_weight": float(w[m].mean()),
                    "zeros": float((w[m] == 0).mean()),
                }
            relations.append(sides)
        hops.append(relations)
    return {"zeros": float((weights[mask] == 0).mean()) if mask.any() else None, "hops": hops}


def compile_evaluate(env, network, params, num_episodes: int = 64) -> None:
    """Compile ``evaluate``'s program ahead for parameters shaped like ``params`` (arrays or
    ``jax.ShapeDtypeStruct``): a later ``evaluate`` of this env and network runs it at once."""
    key = jax.eval_shape(lambda: jax.random.PRNGKey(0))
    _evaluate_program(env, network, num_episodes).lower(params, key).compile()


@functools.lru_cache(maxsize=8)
def _evaluate_program(env, network, num_episodes: int):
    """``evaluate``'s greedy episodes as one jitted function of ``(params, key)``, built once per (env,
    network, episodes): the parameters are data, so a script scoring many checkpoints compiles it once."""

    def run(params, key):
        policy = _policy_with_heads(network, params)
        return _team0(env, acting.records(env, policy, key, env.config.episode_length, num_episodes, auto_reset=False))

    return jax.jit(run)


def play_match(env, red, blue, key, episodes: int = 50) -> tuple[int, int, int]:
    """A game of two teams (soccer): team 0 (red) acts with ``red = (network, params)``, team 1 (blue) with
    ``blue``; greedy. Returns (red wins, blue wins, draws) over ``episodes`` episodes, the wins being the
    scene's ``outcomes`` in team order."""
    if env.num_teams != 2 or len(env.outcomes) != 2:
        raise ValueError(f"cross-play needs a scene of two teams with an outcome each; {env.name} is not one")
    program = _match_program(env, red[0], blue[0], episodes)
    rec = jax.device_get(program(red[1], blue[1], key))
    red_w, blue_w = (int(_ended(rec, metric).sum()) for metric in env.outcomes)
    return red_w, blue_w, episodes - red_w - blue_w


@functools.lru_cache(maxsize=16)
def _match_program(env, red_network, blue_network, episodes: int):
    """``play_match``'s episodes as one jitted function of ``(red_params, blue_params, key)``: a cross-play
    table of k algorithms compiles once per pair of network kinds, not k² times."""
    is_red = jnp.asarray(env.first_team)

    def run(red_params, blue_params, key):
        p_red, p_blue = acting.greedy_policy(red_network, red_params), acting.greedy_policy(blue_network, blue_params)

        def act(obs, k):
            a_red, _ = p_red(obs, k)
            a_blue, _ = p_blue(obs, k)
            return jnp.where(is_red, a_red, a_blue)

        return _team0(env, acting.records(env, act, key, env.config.episode_length, episodes, auto_reset=False))

    return jax.jit(run)


OPPONENTS = ("random", "scripted")
"""``versus``' opponents: a team of uniformly random actions; the scene's scripted team (soccer: every agent
goes for the ball from behind, ``Soccer.scripted_actions``)."""


def versus_random(env, network, params, key, episodes: int = 64, greedy: bool = True) -> dict[str, float]:
    """The greedy team against a team of uniformly random actions, ``episodes`` as red and as many as blue,
    beside two random teams: what a short run has learned when it cannot yet beat itself. ``greedy=False``:
    the team samples its actions from the policy, as in training (early on, the argmax of a nearly uniform
    policy is one fixed direction, and greedy play measures that, not the policy).

    Returns ``win``, ``loss``, ``draw`` (rates over both colours), ``reward_per_step`` (the team's own
    side of the zero-sum reward, shaping included: 0 on average between equal teams) and, where the scene
    has a ball, ``ball_distance``: the team's nearest agent's mean distance to it (m) over the steps played;
    each also as ``random/<name>`` for a random team against a random team. The four games (greedy as red,
    as blue; random as red, as blue) are one jitted program: the team, the policy and its parameters are
    data, not closures, so calls with new parameters reuse the compiled program.
    """
    return versus(env, network, params, key, "random", episodes, greedy)


def versus(
    env, network, params, key, opponent: str = "random", episodes: int = 64, greedy: bool = True
) -> dict[str, float]:
    """``versus_random`` against any of ``OPPONENTS``: the team against ``opponent`` over both colours, and as
    the reference ``<opponent>/<name>``: the opponent's team against a random team (for ``"random"``, two
    random teams), so a score against the scripted team reads beside what the scripted team does to random
    play. Same returns and one jitted program, as ``versus_random``."""
    _check_versus(env, opponent)
    sides, learned = jnp.array([0, 1, 0, 1]), jnp.array([True, True, False, False])
    program = _versus_program(env, network, episodes, greedy)
    res = jax.device_get(program(params, sides, learned, jax.random.split(key, 4), OPPONENTS.index(opponent)))
    out: dict[str, float] = {}
    for prefix, games in (("", slice(0, 2)), (f"{opponent}/", slice(2, 4))):
        out.update({prefix + k: v for k, v in _rates({n: values[games] for n, values in res.items()}).items()})
    return out


def versus_seeds(
    env, network, params, key, opponent: str = "random", episodes: int = 64, greedy: bool = True
) -> tuple[list[dict[str, float]], dict[str, float]]:
    """``versus`` for every seed of ``params`` (a leading seed axis, as a run's seeds are stacked), as one
    program: a list of per-seed results (``win``, ``loss``, ``draw``, ...) and, once, the reference (the
    opponent's team against a random team, keyed without its prefix), which no seed's parameters play in
    and a loop of ``versus`` calls would replay for each seed. Each game has ``versus``' key, but the games
    are not bitwise ``versus``' own: a batch of another shape rounds differently, and play turns that into
    other actions (a greedy argmax of nearly tied logits, the scripted team's choices), so rates differ by an
    episode or two in a hundred (seen on a CPU, reference games included). Within one function, scores are
    reproducible: compare scores from one, not across the two."""
    _check_versus(env, opponent)
    game = _versus_program(env, network, episodes, greedy)
    res = jax.device_get(_versus_seeds_program(game)(params, jax.random.split(key, 4), OPPONENTS.index(opponent)))
    seeds = jax.tree.leaves(params)[0].shape[0]
    return [_rates({k: v[i] for k, v in res["learned"].items()}) for i in range(seeds)], _rates(res["reference"])


@functools.lru_cache(maxsize=8)
def _versus_seeds_program(game):
    """``game`` (a ``_versus_program``) as one jitted function of ``(params with a seed axis, versus' four
    keys, the opponent's index in OPPONENTS)``: each seed's two games as red and as blue, and the two reference
    games once."""
    sides, learned, reference = jnp.array([0, 1]), jnp.array([True, True]), jnp.array([False, False])

    def run(params, keys, opponent):
        mine = jax.vmap(lambda p: game(p, sides, learned, keys[:2], opponent))(params)
        first = jax.tree.map(lambda x: x[0], params)  # not played with: the reference's teams are not learned
        return {"learned": mine, "reference": game(first, sides, reference, keys[2:], opponent)}

    return jax.jit(run)


def _rates(games: dict) -> dict[str, float]:
    out = {name: float(np.mean(values)) for name, values in games.items()}
    out["draw"] = 1.0 - out["win"] - out["loss"]
    return out


def _check_versus(env, opponent: str) -> None:
    if env.num_teams != 2 or len(env.outcomes) != 2:
        raise ValueError(f"versus needs a scene of two teams with an outcome each; {env.name} is not one")
    if opponent not in OPPONENTS:
        raise ValueError(f"opponent must be one of {OPPONENTS}, got {opponent!r}")
    if opponent == "scripted" and (not hasattr(env, "scripted_actions") or env.config.continuous_actions):
        raise ValueError(f"opponent='scripted' needs a scene with a scripted team and discrete actions; {env.name}")


@functools.lru_cache(maxsize=8)
def _versus_program(env, network, episodes: int, greedy: bool):
    """``versus``' four games as one jitted function of ``(params, sides, learned, keys, opponent)``, the
    opponent's index in ``OPPONENTS`` as data: built once per (env, network, episodes, policy kind), so a script
    scoring many checkpoints against every opponent compiles it once. In a game the team on ``side`` plays the
    network (``learned``) or, for the reference, the opponent; the other team plays the opponent or, for the
    reference, random actions. Where the scene has a scripted team its actions are computed every step and
    taken where the opponent is "scripted" (the random draws are the same either way)."""
    team = jnp.asarray(env.team)
    qvel = jnp.zeros(env.mj_model.nv)
    scripted = hasattr(env, "scripted_actions") and not env.config.continuous_actions

    def game(params, side, learned, key, opponent):
        learned_policy = acting.make_policy(network, params, sampled=not greedy)

        def act(obs, k):
            k_net, k_rand = jax.random.split(k)
            rand = jax.random.randint(k_rand, team.shape, 0, env.num_actions)
            other = (
                jnp.where(opponent == OPPONENTS.index("scripted"), env.scripted_actions(obs), rand)
                if scripted
                else rand
            )
            mine = jnp.where(learned, learned_policy(obs, k_net)[0], other)
            theirs = jnp.where(learned, other, rand)
            return jnp.where(team == side, mine, theirs)

        rec = acting.records(env, act, key, env.config.episode_length, episodes, auto_reset=False)
        rec = _team0(env, rec)
        alive = rec["alive"] * 1.0  # [T, E]
        ended = [_ended(rec, metric) for metric in env.outcomes]  # [E] red scored, blue scored
        sign = jnp.where(side == 0, 1.0, -1.0)  # rec["reward"] is team 0's side
        out = {
            "win": jnp.where(side == 0, ended[0], ended[1]).mean(),
            "loss": jnp.where(side == 0, ended[1], ended[0]).mean(),
            "reward_per_step": sign * (rec["reward"] * alive).sum() / alive.sum(),
        }
        if env.has_ball:
            snap = jax.vmap(jax.vmap(lambda q, m: env.snapshot(q, qvel, m)))(rec["qpos"], rec["mocap_pos"])
            d = jnp.linalg.norm(snap.pos - snap.ball_pos[..., None, :], axis=-1)  # [T, E, N]
            nearest = jnp.where(team == side, d, jnp.inf).min(-1)
            out["ball_distance"] = (nearest * alive).sum() / alive.sum()
        return out

    return jax.jit(jax.vmap(game, in_axes=(None, 0, 0, 0, None)))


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
