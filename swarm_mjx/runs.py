"""Run folders: config, metrics, checkpoints and plots.

A run folder holds ``config.json`` (the config tree, ``swarm_mjx.config``), ``metrics.jsonl`` (one line per update),
``tb/`` (TensorBoard events), ``checkpoints/`` (orbax: atomic, the latest two kept), and at the end
``learning_curve.png``, ``attention.png``, ``eval.json`` and ``rollout.mp4``; ``eval.jsonl`` (the periodic greedy
evaluations) and ``portable.npz`` (``save_portable``: the state without its env state, a few MB, for moving a run
between machines). Nothing here unpickles: checkpoints are arrays restored into a template built from the config,
and the config is JSON.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import chex
import jax
import numpy as np
import orbax.checkpoint as ocp


def plain(x):
    """JSON-safe: arrays to lists, NaN/inf to None."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray | jax.Array):
        return plain(np.asarray(x).tolist())
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(plain(obj), indent=1))
    tmp.replace(path)  # atomic: a kill leaves the old file or the new one


def read_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} not found: is this a swarm_mjx run folder?") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from err


class MetricsLog:
    """Appends one JSON line per update (flushed at once, so a kill loses at most the line being written)
    and mirrors scalars to TensorBoard."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / "metrics.jsonl"
        self._file = self.path.open("a")
        try:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(str(run_dir / "tb"))
        except ImportError:  # optional
            self._tb = None

    def write(self, row: dict[str, Any]) -> None:
        self._file.write(json.dumps(plain(row)) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in row.items():
                if isinstance(v, list) and v and all(isinstance(x, float | int) for x in v):
                    v = float(np.nanmean(v)) if not all(np.isnan(v)) else None
                if isinstance(v, float | int) and v is not None and math.isfinite(v):
                    self._tb.add_scalar(k, v, row["env_steps"])

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def append_row(path: Path, row: dict[str, Any]) -> None:
    """One JSON line at the end of ``path`` (a jsonl log such as ``eval.jsonl``)."""
    with path.open("a") as f:
        f.write(json.dumps(plain(row)) + "\n")


def read_metrics(run_dir: Path) -> list[dict]:
    """The rows of ``metrics.jsonl``; a last line cut short by a kill is skipped."""
    return read_rows(run_dir / "metrics.jsonl")


def read_rows(path: Path) -> list[dict]:
    """The rows of a jsonl log; a last line cut short by a kill is skipped."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


class Checkpoints:
    """Orbax ``CheckpointManager`` over ``run_dir/checkpoints``: saves are atomic (written to a temporary
    folder, then renamed), so a half-written checkpoint left by a kill is never seen as a step."""

    def __init__(self, run_dir: Path, max_to_keep: int = 2):
        self.dir = (run_dir / "checkpoints").absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        # The handler named up front, so that a step's metadata can be read before any restore (below).
        self._mngr = ocp.CheckpointManager(self.dir, options=options, item_handlers=ocp.StandardCheckpointHandler())

    @staticmethod
    def has_any(run_dir: Path) -> bool:
        """Whether ``run_dir/checkpoints`` holds a saved step (readable or not), without opening it."""
        folder = run_dir / "checkpoints"
        return folder.is_dir() and any(p.is_dir() and p.name.isdigit() for p in folder.iterdir())

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def save(self, step: int, tree) -> None:
        chex.assert_tree_all_finite(_floats(tree))  # never checkpoint NaN parameters
        self._mngr.save(step, args=ocp.args.StandardSave(_by_path(tree)))

    def steps(self) -> list[int]:
        """The saved steps, oldest first."""
        return sorted(self._mngr.all_steps())

    def restore(self, template, step: int | None = None):
        """Restore into the structure of ``template``; errors name the folder and what is wrong."""
        step = self.latest() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.dir}")
        folder = self.dir / str(step)
        if not any(p.is_file() for p in folder.rglob("*")):
            raise ValueError(f"checkpoint {folder} is empty (its save was cut short, or its files were removed)")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _by_path(template))
        self._check_shapes(step, folder, abstract)
        try:
            flat = self._mngr.restore(step, args=ocp.args.StandardRestore(abstract))
        except Exception as err:
            raise _mismatch(
                f"checkpoint {folder}",
                f" (shapes or structure differ, or the files are damaged): {type(err).__name__}: {err}",
            ) from err
        leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
        out = [flat.get(jax.tree_util.keystr(p), x) for p, x in leaves]
        out = [_placed_as(y, x) for (_, x), y in zip(leaves, out, strict=True)]
        return jax.tree_util.tree_unflatten(treedef, out)

    def _check_shapes(self, step: int, folder: Path, abstract: dict) -> None:
        """ValueError naming the first array whose stored shape differs from ``abstract``'s, from the step's
        metadata, before any array is read (a restore that orbax refuses part-way leaves its reads unfinished).
        Metadata that cannot be read is left to the restore, whose error then says what is wrong."""
        try:
            stored = {k: tuple(v.shape) for k, v in self._mngr.item_metadata(step).items()}
        except Exception:  # damaged or missing metadata: the restore below reports it
            return
        for name, want in abstract.items():
            got = stored.get(name)
            if got != tuple(want.shape):
                found = "missing" if got is None else f"shaped {list(got)}"
                raise _mismatch(f"checkpoint {folder}", f": {name} is {found}, this run's is shaped {list(want.shape)}")

    def restore_newest(self, template) -> tuple[Any, int]:
        """(tree, step) of the newest checkpoint that restores into ``template``.

        Newer ones that do not are moved aside to ``checkpoints/<step>.unreadable`` (so the run can save
        those steps again) and named on stdout; if none restores, ValueError lists why each failed.
        """
        failed: list[tuple[int, ValueError]] = []
        for step in reversed(self.steps()):
            try:
                tree = self.restore(template, step)
            except ValueError as err:
                failed.append((step, err))
                continue
            for bad, err in failed:
                aside = self.dir / f"{bad}.unreadable"
                (self.dir / str(bad)).rename(aside)
                print(f"checkpoint {bad} is unreadable ({err}); moved aside to {aside}", flush=True)
            if failed:
                self._mngr.reload()
                print(f"resuming from the newest readable checkpoint, {step}", flush=True)
            return tree, step
        if not failed:
            raise FileNotFoundError(f"no checkpoint in {self.dir}")
        raise ValueError(f"no checkpoint in {self.dir} restores: " + "; ".join(str(err) for _, err in failed))

    def close(self) -> None:
        self._mngr.wait_until_finished()
        self._mngr.close()

    def __enter__(self) -> Checkpoints:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _mismatch(what, detail: str) -> ValueError:
    """The error for a saved file that another run's configuration wrote: ``what`` names it, ``detail`` how."""
    return ValueError(f"{what} does not match this run's configuration{detail}")


PORTABLE = "portable.npz"
"""The portable checkpoint's file name in a run folder."""


def save_portable(path: Path, tree, meta: dict[str, Any]) -> None:
    """Write ``tree``'s arrays (None leaves: left out) and ``meta`` (JSON) to one ``.npz``, atomically
    (a temporary file, then ``os.replace``): a kill leaves the old file or the new one."""
    chex.assert_tree_all_finite(_floats(tree))
    arrays = {k: np.asarray(v) for k, v in _by_path(jax.device_get(tree)).items()}
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, __meta__=np.array(json.dumps(plain(meta))), **arrays)
    os.replace(tmp, path)


def load_portable(path: Path, template) -> tuple[Any, dict[str, Any]]:
    """(tree shaped like ``template``, meta) from ``save_portable``'s file; ValueError naming the file and
    the first array that is missing or shaped otherwise (another run's configuration)."""
    stored, meta = _read_portable(path)
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for p, x in leaves:
        name, want = jax.tree_util.keystr(p), np.shape(x)
        if np.size(x) == 0:
            out.append(x)
            continue
        got = stored.get(name)
        if got is None or got.shape != want or got.dtype != np.asarray(x).dtype:
            found = "missing" if got is None else f"{got.dtype}{list(got.shape)}"
            raise _mismatch(path, f": {name} is {found}, expected {np.asarray(x).dtype}{list(want)}")
        out.append(got)
    return jax.tree_util.tree_unflatten(treedef, out), meta


def _read_portable(path: Path, prefix: str = "") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """({array name: array} of the names starting with ``prefix``, meta) of ``save_portable``'s file;
    ValueError naming the file if it cannot be read as one."""
    try:
        with np.load(path, allow_pickle=False) as f:
            stored = {k: f[k] for k in f.files if k.startswith(prefix) and k != "__meta__"}
            meta = json.loads(str(f["__meta__"]))
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{path} is not a readable portable checkpoint: {err}") from err
    return stored, meta


PARAMS = "params.npz"
"""A finished run's parameters alone (``save_params_only``), beside its portable checkpoint: what a curriculum run
starts from (``--init-from`` a run folder reads it where the checkpoint is absent), a third of its size (no Adam
moments), so that a GPU call can carry more of them."""


def save_params_only(portable: Path, out: Path) -> Path:
    """Write the parameters and meta of the portable checkpoint ``portable`` alone to ``out`` (atomically), a
    file ``load_params`` reads as it reads the whole checkpoint; ``out``. ValueError naming ``portable`` if it is
    not a portable checkpoint or holds no parameters."""
    stored, meta = _read_portable(portable, ".params")
    if not stored:
        raise ValueError(f"{portable} holds no parameters (no array named .params...)")
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("wb") as f:
        np.savez(f, __meta__=np.array(json.dumps(plain(meta))), **stored)
    os.replace(tmp, out)
    return out


def params_file(run_dir: Path) -> Path | None:
    """The file of ``run_dir`` that its parameters load from (``load_params``): its portable checkpoint, else its
    parameters alone (``PARAMS``); None if it holds neither."""
    for name in (PORTABLE, PARAMS):
        if (run_dir / name).is_file():
            return run_dir / name
    return None


class ParamsOnly(NamedTuple):
    """A portable checkpoint cut to its parameters (a shipped policy): the same array names as a run's."""

    params: Any


def load_params(path: Path, template) -> tuple[Any, dict[str, Any]]:
    """(parameters shaped like ``template`` [S, ...], meta) from a portable checkpoint, whole or cut to its
    parameters (``ParamsOnly``): seed i from the file's seed i where it holds S seeds, every seed from its one
    where it holds one. ValueError naming the file and the first array that does not fit."""
    stored, meta = _read_portable(path, ".params")
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    seeds = np.shape(leaves[0][1])[0]
    other = sorted({v.shape[0] for v in stored.values()} - {1, seeds})
    if other:
        raise ValueError(f"{path} holds the parameters of {other[0]} seeds; this run has {seeds} (--num-seeds)")
    out = []
    for p, x in leaves:
        name, want = ".params" + jax.tree_util.keystr(p), np.shape(x)
        got = stored.get(name)
        if got is None or got.shape[1:] != want[1:] or got.dtype != np.asarray(x).dtype:
            found = "missing" if got is None else f"{got.dtype}{list(got.shape[1:])}"
            expected = f"{np.asarray(x).dtype}{list(want[1:])}"
            raise ValueError(f"{path} does not fit this run's network: {name} is {found}, expected {expected}")
        out.append(np.broadcast_to(got, want).copy())
    return jax.tree_util.tree_unflatten(treedef, out), meta


def portable_meta(path: Path) -> dict[str, Any]:
    """The meta ``save_portable`` stored (the counters ``update``, ``env_steps``, ``episodes``; the run's
    config where it has one), without reading the arrays; ValueError naming the file if it is not one."""
    return _read_portable(path, prefix="__meta__")[1]  # no array name starts with it


def _placed_as(restored, like):
    """``restored`` placed as ``like`` is: on its sharding if it is committed to one, else uncommitted on the
    default device, as a jitted function's outputs are. Orbax's arrays carry a sharding over an empty mesh:
    a jitted update called on them compiled again at every call (its jit cache grew by a program a call;
    2-16 s a call for a coverage-3 PPO update on a CPU), and committed arrays where the run's own are not
    would compile it once more."""
    if restored is like:  # a zero-size leaf, taken from the template
        return restored
    if isinstance(like, jax.Array) and like.committed:
        return jax.device_put(restored, like.sharding)
    return jax.device_put(np.asarray(restored))


def _by_path(tree) -> dict:
    """{path: leaf} for the non-empty leaves (orbax cannot save zero-size arrays; mjx.Data has some)."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(p): x for p, x in leaves if np.size(x) > 0}


def _floats(tree):
    return [x for x in jax.tree.leaves(tree) if np.issubdtype(np.asarray(x).dtype, np.floating)]


# ----- plots ---------------------------------------------------------------------------------------
def plot_learning_curve(rows: list[dict], path: Path, title: str, keys: tuple[str, ...]) -> None:
    """The metrics ``keys`` (those the rows hold) against env steps; mean and spread over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([r["env_steps"] for r in rows])
    keys = [k for k in keys if k in rows[0]]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.5 * len(keys), 3.4), squeeze=False)
    for ax, k in zip(axes[0], keys, strict=True):
        y = np.array([[np.nan if v is None else v for v in np.atleast_1d(r[k])] for r in rows], float)
        with warnings.catch_warnings():  # updates in which no episode ended are NaN: gaps in the curve
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(y, 1), np.nanstd(y, 1)
        ax.plot(x, mean)
        ax.fill_between(x, mean - std, mean + std, alpha=0.25)
        ax.set_xlabel("env steps")
        ax.set_title(k)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _heatmap(ax, a: np.ndarray, boundaries: list[int], title: str, vmax=None):
    """One [N, N] attention panel (already reordered) with the group boundaries drawn in white."""
    im = ax.imshow(a, cmap="viridis", vmin=0, vmax=vmax)
    for b in boundaries:
        ax.axhline(b - 0.5, color="w", lw=1)
        ax.axvline(b - 0.5, color="w", lw=1)
    ax.set_title(title, fontsize=9)
    return im


def plot_attention(attention: np.ndarray, order: np.ndarray, boundaries: list[int], path: Path, title: str) -> None:
    """Heatmap of a mean attention matrix [N, N] with agents reordered by ``order`` and team boundaries drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 4.0))
    im = _heatmap(ax, np.asarray(attention)[np.ix_(order, order)], boundaries, title)
    ax.set_xlabel("attended agent j")
    ax.set_ylabel("agent i")
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


RELATIONS = {1: ("all",), 2: ("mates", "opponents")}
"""The GNN's relation names by relation count (``swarm_mjx.nn.attention.relation_masks``'s order)."""


def plot_attention_heads(
    heads: np.ndarray, order: np.ndarray, boundaries: list[int], path: Path, title: str
) -> np.ndarray:
    """One heatmap per hop (rows) and relation x head (columns) of ``heads`` [L, R, H, N, N], agents reordered
    by ``order`` with the group boundaries drawn, on one colour scale. Returns the panels as drawn
    [L, R * H, N, N] (column r * H + h: relation r, head h)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = np.asarray(heads)
    n_hops, n_rel, n_heads = heads.shape[:3]
    panels = heads[..., order, :][..., order].reshape(n_hops, n_rel * n_heads, *heads.shape[-2:])
    names = RELATIONS.get(n_rel, tuple(f"relation {r}" for r in range(n_rel)))
    fig, axes = plt.subplots(
        n_hops, n_rel * n_heads, figsize=(2.0 * n_rel * n_heads + 1.2, 2.4 * n_hops + 0.6), squeeze=False
    )
    vmax = max(float(panels.max()), 1e-9)
    for hop, col in np.ndindex(n_hops, n_rel * n_heads):
        r, h = divmod(col, n_heads)
        ax = axes[hop, col]
        # No fraction of zeros per panel: the other relation's pairs are zeros by construction, not sparsity.
        im = _heatmap(ax, panels[hop, col], boundaries, f"hop {hop + 1}\n{names[r]}, head {h + 1}", vmax)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes, shrink=0.8)
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return panels
