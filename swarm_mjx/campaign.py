"""A grid of runs trained across short leases: a manifest, ``results/``, one bundle per call, the report.

    grid = campaign.load_manifest(Path("train/campaign.json"))       # [Entry], smallest first
    campaign.train(grid, budget=540, results=Path("results"), bundle_out=Path("$OUT"))   # on the GPU
    campaign.unpack(Path("bundle-....tar.gz"), Path("results"))      # on the CPU: results/ grows
    campaign.carry_paths(grid, Path("results"))                      # the checkpoints the next call needs
    campaign.report(Path("results"), Path("docs/results/campaign"))  # every figure and table

A call of ``train`` takes the unfinished runs in a fixed order, resumes each from ``results/<run>/portable.npz``
(fresh episodes; ``swarm_mjx.driver``), trains until its wall-clock budget is spent (stopping between jitted
chunks, saved) and packs what it changed into bundles of at most 16 MiB (``bundle-<UTC time>[-<i>of<n>].tar.gz``):
per run its portable checkpoint, ``config.json``, ``metrics.jsonl``, ``eval.jsonl`` (the greedy evaluations
every 320 training episodes) and, once finished, ``eval.json``. ``unpack`` puts those into ``results/`` with
``progress.json`` (the checkpoint's counters, written from it); the next call continues from there.

The checkpoints (about 3 MB per seed) are git-ignored (``results/*/portable.npz``), as is a finished run's
``params.npz`` (its parameters alone, a third of that, written by ``unpack``: what a curriculum run starts from
and a call carries), but for what a later call needs: ``keep_needed`` re-includes in ``results/.gitignore`` the
parameters of finished curriculum sources and the checkpoints of unfinished runs, for only what is committed
reaches another checkout. Everything else in ``results/`` is small and committed, and ``progress``,
``finished``, the status and the report read ``progress.json`` where the checkpoint is absent (a clean clone).
A GPU call therefore sees only the checkpoints it is given: it names ``carry_paths``' paths
(``train/campaign.py --carry``) in its carry list. ``train`` never restarts a run whose checkpoint did not
travel (it skips it, naming the path to carry) and a curriculum run whose finished source's parameters are not
there waits; a finished run needs none. The manifest is JSON::

    {"defaults": {"algo": "ppo", "preset": "gpu", "seeds": 3, "total_steps": 20000000, "set": {}},
     "grid": [{"scene": "coverage", "n_agents": [30], "attention": ["sparse", "dense", "sparsemax"]}]}

Each grid entry is merged over ``defaults``; ``n_agents`` and ``attention`` may be lists (their product is
taken); ``set`` maps field paths of the config tree (``"learner.num_envs"``) to values; ``tag`` (letters,
digits, ``.``, ``_``) ends the run's name, for variants the network's label does not name (a learner setting).
One run trains its ``seeds`` seeds together (``vmap``), so its folder holds every seed's curve.
``"curriculum": true`` with a list of ``n_agents``: each size after the first starts from the parameters the
run of the size before it finished with (``--init-from``; the network does not depend on n), named
``<scene>-<n>-<network>-cur``; the first size is the plain run (shared with a grid entry that asks for it
too); ``total_steps`` may then be a list, one per size. A run whose source is not finished waits for it. Runs
are folders of ``results/`` by name, so two manifests that name the same run with the same config share it
(the paper's grid continues the ladder's coverage curricula at n = 30).
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
import traceback
import warnings
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

import swarm_mjx
from swarm_mjx import config, driver, runs
from swarm_mjx.config import Config

BUNDLE_LIMIT = 16 * 2**20
"""Bytes a lease returns per file. A run's files go whole into one bundle file; a call whose runs do not fit
one (3 seeds of the paper's network are about 10 MB of parameters and Adam moments) writes parts."""
MAX_PARTS = 8
"""Files a lease returns: a call stops starting runs whose files would need more bundle parts."""
PROGRESS = "progress.json"
"""A run folder's copy of its portable checkpoint's counters (``COUNTERS``): committed, where the checkpoint is
git-ignored, so that a clone without checkpoints still knows each run's progress."""
COUNTERS = ("update", "env_steps", "episodes")
FILES = (runs.PORTABLE, "config.json", "metrics.jsonl", "eval.jsonl", "eval.json", PROGRESS)
"""A run's files in ``results/<run>/`` and in a bundle (``unpack`` writes ``progress.json`` from the bundle's
checkpoint, whatever copy the bundle holds)."""
CARRY_LIMIT = 24 * 2**20
"""Bytes of checkpoints ``carry_paths`` names by default: the GPU machine receives at most 64 MiB of working
tree and carried paths, and the wheels (``.whl/``) take 38 of them."""
CARRY_PATHS = 7
"""Paths ``carry_paths`` names at most: a call carries 8 paths, one of them ``.whl``."""
START_MARGIN = 0.15
"""A call starts no further run with less than this fraction of its budget left (building and compiling a
run, and its final evaluation, take time the deadline between chunks does not see)."""
CALLS = "calls.jsonl"
"""``results/``'s log of the calls unpacked into it (budget, time used, device, runs touched)."""
TRANSFER = "transfer.json"
"""A run folder's transfer scores (``transfer_report``), committed: they outlive the run's parameters."""


class Entry(NamedTuple):
    """One run of the grid: its folder name under ``results/``, its whole config and, in a curriculum, the
    run whose final parameters it starts from."""

    name: str
    cfg: Config
    source: str | None = None
    keep: bool = False  # the manifest's ``"keep": true``: its parameters are kept once it has finished (keep_needed)


# ----- the manifest ---------------------------------------------------------------------------------
def _set(cfg: Config, path: str, value, full: str | None = None) -> Config:
    """``cfg`` with the field at ``path`` (``"learner.num_envs"``) replaced; ValueError for an unknown path."""
    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(cfg) or head not in {f.name for f in dataclasses.fields(cfg)}:
        raise ValueError(f"manifest: no config field {(full or path)!r}")
    inner = getattr(cfg, head)
    return dataclasses.replace(cfg, **{head: _set(inner, rest, value, full or path) if rest else value})


def _entry(spec: dict[str, Any]) -> Entry:
    cfg = config.preset(spec.get("algo", "ppo"), spec.get("preset", "gpu"))
    n = spec.get("n_agents")
    sets = {
        "env.scene": spec["scene"],
        "env.n_agents": n,
        "learner.total_steps": spec.get("total_steps", cfg.learner.total_steps),
        "run.num_seeds": spec.get("seeds", 1),
        "run.seed": spec.get("seed", 0),
        "run.video": False,
        "run.exact_checkpoint": False,  # a call returns the portable checkpoints only
        **({"network.attention": spec["attention"]} if "attention" in spec else {}),
        **spec.get("set", {}),
    }
    for path, value in sets.items():
        cfg = _set(cfg, path, value)
    cfg.validate()
    n = cfg.env.make().n_agents if n is None else n
    tag = spec.get("tag")
    if tag is not None and not (isinstance(tag, str) and tag.replace("_", "").replace(".", "").isalnum()):
        raise ValueError(f"manifest: a tag is letters, digits, '.' or '_' (it ends the run's name), got {tag!r}")
    keep = spec.get("keep", False)
    if not isinstance(keep, bool):
        raise ValueError(f'manifest: "keep" is true or false (keep the finished run\'s parameters), got {keep!r}')
    return Entry(f"{cfg.env.scene}-{n}-{cfg.network.label}" + (f"-{tag}" if tag else ""), cfg, keep=keep)


def _curriculum(merged: dict[str, Any]) -> list[Entry]:
    """A curriculum item's runs: per attention, the sizes in the manifest's order, each from the one before;
    ``total_steps`` one number for every size or a list of one per size."""
    ns = merged.get("n_agents")
    if not isinstance(ns, list) or len(ns) < 2:
        raise ValueError(f"manifest: a curriculum needs a list of two or more n_agents, got {ns!r}")
    steps = merged.get("total_steps")
    if isinstance(steps, list) and len(steps) != len(ns):
        raise ValueError(f"manifest: a curriculum's total_steps list needs one per n_agents {ns}, got {steps}")
    steps = steps if isinstance(steps, list) else [steps] * len(ns)
    attentions = merged["attention"] if isinstance(merged.get("attention"), list) else [merged.get("attention")]
    entries = []
    for attention in attentions:
        spec = merged if attention is None else {**merged, "attention": attention}
        previous = None
        for n, total in zip(ns, steps, strict=True):
            entry = _entry({**spec, "n_agents": n, **({} if total is None else {"total_steps": total})})
            if previous is not None:
                entry = Entry(f"{entry.name}-cur", entry.cfg, previous, entry.keep)
            entries.append(entry)
            previous = entry.name
    return entries


ITEM_KEYS = frozenset(
    "scene n_agents attention total_steps seeds seed algo preset set tag keep curriculum note".split()
)
"""What a manifest's ``defaults`` and each ``grid`` item may say (``expand``); a config field goes in ``set``."""


def _check_keys(where: str, given: dict[str, Any], allowed: frozenset[str]) -> None:
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(f"manifest: {where} has unknown keys {unknown}; expected some of {sorted(allowed)}")


def expand(manifest: dict[str, Any]) -> list[Entry]:
    """The manifest's runs, smallest first (agents, then env steps, then seeds; ties in manifest order). A key
    it does not know (``ITEM_KEYS``; a typo such as ``"kepp"``) is a ValueError, not ignored."""
    _check_keys("the manifest", manifest, frozenset({"note", "defaults", "grid"}))
    if "grid" not in manifest:
        raise ValueError('manifest: no "grid" (the list of runs)')
    defaults = manifest.get("defaults", {})
    _check_keys('"defaults"', defaults, ITEM_KEYS)
    entries = []
    for i, item in enumerate(manifest["grid"]):
        _check_keys(f"grid item {i}", item, ITEM_KEYS)
        merged = {**defaults, **item, "set": {**defaults.get("set", {}), **item.get("set", {})}}
        if merged.pop("curriculum", False):
            entries += _curriculum(merged)
            continue
        if isinstance(merged.get("total_steps"), list):
            raise ValueError('manifest: a list of total_steps (one per size) needs "curriculum": true')
        axes = {k: v for k, v in merged.items() if k in ("n_agents", "attention") and isinstance(v, list)}
        for values in itertools.product(*axes.values()):
            entries.append(_entry({**merged, **dict(zip(axes, values, strict=True))}))
    entries = list(dict.fromkeys(entries))  # a curriculum's first size may be a grid entry's run as well
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ValueError(f"manifest: runs named twice: {sorted({n for n in names if names.count(n) > 1})}")
    unknown = sorted({e.source for e in entries if e.source is not None} - set(names))
    if unknown:
        raise ValueError(f"manifest: curriculum sources that are not runs of it: {unknown}")

    def size(e: Entry):
        return (e.cfg.env.n_agents or 0, e.cfg.learner.total_steps, e.cfg.run.num_seeds)

    return sorted(entries, key=size)  # stable: ties keep the manifest's order


def load_manifest(path: Path) -> list[Entry]:
    return expand(runs.read_json(path))


# ----- progress -------------------------------------------------------------------------------------
def _counters(path: Path) -> dict[str, Any]:
    """A portable checkpoint's counters (``COUNTERS``, those its meta has)."""
    meta = runs.portable_meta(path)
    return {k: meta[k] for k in COUNTERS if k in meta}


def progress(folder: Path) -> dict[str, Any] | None:
    """A run folder's counters (``update``, ``env_steps``, ``episodes``): its portable checkpoint's where it
    holds one, else its ``progress.json``'s (a clone without checkpoints), else None."""
    if (folder / runs.PORTABLE).is_file():
        return _counters(folder / runs.PORTABLE)
    if (folder / PROGRESS).is_file():
        return runs.read_json(folder / PROGRESS)
    return None


def _stranded(folder: Path) -> dict[str, Any] | None:
    """The counters of a run that has trained (``update`` > 0) but whose checkpoint is not in ``folder``: one
    that cannot continue here and must not restart; None for any other."""
    meta = progress(folder)
    stranded = meta is not None and meta["update"] > 0 and not (folder / runs.PORTABLE).is_file()
    return meta if stranded else None


def finished(folder: Path, entry: Entry) -> bool:
    """Trained to the manifest's env steps and evaluated at the end (``eval.json``)."""
    meta = progress(folder)
    done = meta is not None and meta["update"] >= entry.cfg.learner.num_updates
    return done and (folder / "eval.json").is_file()


def source_finished(source: Path, name: str, by_name: dict[str, Entry]) -> bool:
    """Whether the curriculum source ``name`` is finished in its folder ``source``: by its manifest entry where
    ``by_name`` has one, else (a run of another manifest) once evaluated (``eval.json``)."""
    known = by_name.get(name)
    return finished(source, known) if known else (source / "eval.json").is_file()


KEEP_IGNORE = ".gitignore"
"""``results/.gitignore``, written by ``keep_needed``: it re-includes the files a later call needs that the
top-level ``.gitignore`` ignores with the rest of the checkpoints."""


def keep_needed(manifests: list[list[Entry]], results: Path) -> list[Path]:
    """Make what a later call of ``manifests`` needs committable, for only what is committed reaches a later
    session's checkout: (re)write ``results/.gitignore`` re-including

    - the parameters alone (``params.npz``) of every finished curriculum source that an unfinished run still starts
      from, written from its checkpoint where only that is here (about 1 MB a seed): without them its curriculum
      runs are stranded in every other checkout. Once every run it starts is finished it is no longer kept (each
      committed version stays in git's history): the device's working tree holds 64 MiB, and the ladder's
      sources alone came to 45 MB on 2026-12-22;
    - the checkpoint (``portable.npz``, about 3 MB a seed) of every unfinished run that has one: without it the
      run cannot continue in another checkout (``train`` never restarts it);
    - the parameters of each scene and network's best finished run (``best_finished``), what a later session ships
      (``scripts/ship_policy.py``): on 2026-12-23 the best formation-6 run's were lost once it finished, as no
      later run started from it;
    - the parameters of every finished run its manifest marks ``"keep": true``, for what the CPU measures of it
      later whether it learnt or not (a failed run's sampled success, say: formation-10's runs of 2026-12-24 made
      0.00 and their parameters were not kept).

    Returns the files re-included, sorted. Every other run's ``params.npz`` and ``portable.npz`` stay ignored (they
    would grow the repository by a few hundred MB over the grid); a checkpoint committed while its run was
    unfinished stays tracked, at its last committed version, until ``git rm --cached``."""
    kept = set()
    for entries in manifests:
        by_name = {e.name: e for e in entries}
        waiting = {e.source for e in entries if e.source is not None and not finished(results / e.name, e)}
        marked = {e.name for e in entries if e.keep}
        for source in sorted(waiting | marked | set(best_finished(entries, results))):
            folder = results / source
            if not source_finished(folder, source, by_name):
                continue
            if not (folder / runs.PARAMS).is_file() and (folder / runs.PORTABLE).is_file():
                runs.save_params_only(folder / runs.PORTABLE, folder / runs.PARAMS)
            if (folder / runs.PARAMS).is_file():
                kept.add(folder / runs.PARAMS)
        for e in entries:
            folder = results / e.name
            if (folder / runs.PORTABLE).is_file() and not finished(folder, e):
                kept.add(folder / runs.PORTABLE)
    _write_keep_ignore(
        results,
        sorted(kept),
        "# written by swarm_mjx.campaign.keep_needed (train/campaign.py --unpack): what a later call needs, committed",
        "# so that any checkout can go on: finished curriculum sources' parameters, unfinished runs' checkpoints",
    )
    return sorted(kept)


BEST_SUCCESS = 0.5
"""The final greedy success (``eval.json``) a run needs to be its scene and network's best (``best_finished``)."""


def best_finished(entries: list[Entry], results: Path) -> list[str]:
    """Per scene and network (``GNNConfig.label``), the finished run of ``entries`` with the most agents, and of
    those the highest final greedy success, among those that reach ``BEST_SUCCESS`` and whose parameters are here
    (``params.npz`` or the checkpoint): what to ship. Names, sorted. Soccer has no success rate and so no best
    here: its cross-play (``--versus``) ranks its runs."""
    best: dict[tuple[str, str], tuple[int, float, str]] = {}
    for e in entries:
        folder = results / e.name
        if not finished(folder, e) or runs.params_file(folder) is None:
            continue
        success = runs.read_json(folder / "eval.json").get("success_rate")
        if success is None or success < BEST_SUCCESS:
            continue
        n = swarm_mjx.config_for(e.cfg.env.scene, **e.cfg.env.overrides()).n_agents
        key, rank = (e.cfg.env.scene, e.cfg.network.label), (n, success, e.name)
        best[key] = max(best.get(key, rank), rank)
    return sorted(name for _, _, name in best.values())


def _write_keep_ignore(results: Path, paths: list[Path], *comment: str) -> None:
    """``results/.gitignore`` re-including ``paths`` (the top-level ``.gitignore`` ignores every checkpoint)."""
    lines = [*comment, *(f"!/{p.relative_to(results).as_posix()}" for p in paths)]
    results.mkdir(parents=True, exist_ok=True)
    tmp = results / (KEEP_IGNORE + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(results / KEEP_IGNORE)  # atomic


def _git(results: Path, *args: str) -> bytes:
    """``git args...`` run in ``results``; its stdout. OSError (no git) or CalledProcessError (not a work tree)."""
    return subprocess.run(["git", *args], cwd=results, capture_output=True, check=True).stdout


def _tracked_checkpoints(results: Path) -> list[Path] | None:
    """The checkpoints and parameters under ``results`` that git tracks (sorted); None where ``results`` is in no
    git work tree or git is not installed."""
    try:
        listed = _git(results, "ls-files", "-z", "--", f"*/{runs.PORTABLE}", f"*/{runs.PARAMS}")
    except (OSError, subprocess.CalledProcessError):
        return None
    return sorted(results / name for name in listed.decode().split("\0") if name)


def tracked_unneeded(results: Path, kept: list[Path]) -> list[Path]:
    """The checkpoints and parameters under ``results`` that git tracks but ``kept`` (``keep_needed``'s answer)
    no longer holds: committed while their run was unfinished or a source was waited for, now only growing the
    repository with every version committed. Sorted; empty where ``results`` is in no git work tree or git is
    not installed (nothing to untrack)."""
    wanted = {p.resolve() for p in kept}
    return [p for p in _tracked_checkpoints(results) or [] if p.resolve() not in wanted and p.is_file()]


TRIM_MARK = "swarm-mjx-device-trim.json"
"""In the git directory (never committed, never carried): what ``trim_for_call`` untracked, for ``untrim``."""


def _trim_mark(results: Path) -> Path:
    return Path(_git(results, "rev-parse", "--absolute-git-dir").decode().strip()) / TRIM_MARK


_GUARD = """#!/bin/sh
# written by swarm_mjx.campaign.trim_for_call, removed by untrim: no commit while results/ is trimmed for a call
if [ -e "{mark}" ]; then
  echo "results/ is trimmed for a GPU call: python train/campaign.py --device-untrim (or --unpack) first" >&2
  exit 1
fi
"""


def _guard_hook(results: Path) -> Path:
    """The repository's pre-commit hook (``core.hooksPath`` respected)."""
    return results / _git(results, "rev-parse", "--git-path", "hooks/pre-commit").decode().strip()


TRIM_LIMIT = 32 * 2**20
"""``trim_for_call``'s default: MiB of checkpoints a call's tree keeps. On 2026-12-22 the rest of the tree was
12 MiB and the slimmed wheels (``scripts/slim_mujoco_wheel.sh``) 15 MiB of the 64 a call carries."""


def trim_for_call(entries: list[Entry], results: Path, limit_bytes: int = TRIM_LIMIT) -> list[Path]:
    """Make one GPU call's working tree carry only the committed checkpoints that call needs.

    A device call carries every tracked file, and the working tree with the wheels may hold 64 MiB; the
    checkpoints committed so that any checkout can go on (``keep_needed``) pass that as the grid grows. This
    untracks (``git rm --cached``; the files stay here) every tracked checkpoint under ``results`` that
    ``carry_paths(entries, results, limit_bytes)`` does not name (in any number: they are no carry list), and
    rewrites ``results/.gitignore`` to re-include only those named, so that the rest neither travels nor shows
    as untracked. It records what it did in the git directory; ``untrim`` (and ``--unpack``, which calls it) puts
    the index back as committed and ``results/.gitignore`` as it was; between the two a pre-commit hook refuses
    commits, which would commit the untracking (where the repository has no hook of its own). Returns the paths
    untracked. ValueError where the tree is trimmed already or ``results`` is in no git work tree."""
    tracked = _tracked_checkpoints(results)
    if tracked is None:
        raise ValueError(f"{results} is in no git work tree (or git is not installed): nothing to trim")
    mark = _trim_mark(results)
    if mark.exists():
        raise ValueError(f"the tree is trimmed already ({mark}); train/campaign.py --device-untrim first")
    need = carry_paths(entries, results, limit_bytes, max_paths=len(entries) + 1)
    wanted = {p.resolve() for p in need}
    dropped = [p for p in tracked if p.resolve() not in wanted]
    hook = _guard_hook(results)
    guarded = not hook.exists()  # a hook of the repository's own is left alone (and the guard goes without)
    ignore = results / KEEP_IGNORE
    record = {
        "results": str(results.resolve()),
        "dropped": [str(p.resolve()) for p in dropped],
        "ignore_before": ignore.read_text() if ignore.is_file() else None,  # put back as it was by untrim
        "guard": str(hook.resolve()) if guarded else None,
    }
    runs.write_json(mark, record)
    if guarded:  # a commit now would commit the untracking: refuse it until untrim
        hook.parent.mkdir(parents=True, exist_ok=True)
        hook.write_text(_GUARD.format(mark=mark))
        hook.chmod(0o755)
    _write_keep_ignore(
        results,
        need,  # carry_paths names paths under results only
        "# written by swarm_mjx.campaign.trim_for_call (train/campaign.py --device-trim) for one GPU call: the",
        "# committed version comes back with --device-untrim or --unpack; commit nothing in between",
    )
    try:
        if dropped:
            _git(results, "rm", "-q", "--cached", "--", *(str(p.resolve()) for p in dropped))
    except BaseException:
        untrim(results)  # as committed again, then the error
        raise
    return dropped


def untrim(results: Path) -> list[Path]:
    """Undo ``trim_for_call``: the index entries of the checkpoints it untracked as committed (HEAD), and
    ``results/.gitignore`` as it was before. Returns the paths tracked again; empty where the tree is not
    trimmed (or not in git)."""
    try:
        mark = _trim_mark(results)
    except (OSError, subprocess.CalledProcessError):
        return []
    if not mark.exists():
        return []
    record = json.loads(mark.read_text())
    dropped = [Path(p) for p in record["dropped"]]
    if dropped:
        _git(results, "reset", "-q", "HEAD", "--", *map(str, dropped))  # their index entries as committed
    ignore, before = results / KEEP_IGNORE, record["ignore_before"]
    if before is None:
        ignore.unlink(missing_ok=True)
    else:
        ignore.write_text(before)
    guard = record.get("guard")
    if guard and Path(guard).is_file() and Path(guard).read_text() == _GUARD.format(mark=mark):
        Path(guard).unlink()
    mark.unlink()
    return dropped


def travelling_bytes(path: Path) -> int:
    """The bytes a device call copies from the git work tree holding ``path``: tracked files and untracked files
    git does not ignore (the carried paths come on top)."""
    root = Path(_git(path, "rev-parse", "--show-toplevel").decode().strip())
    names = _git(root, "ls-files", "-z", "--cached", "--others", "--exclude-standard").decode().split("\0")
    return sum((root / n).stat().st_size for n in dict.fromkeys(names) if n and (root / n).is_file())


def status_lines(entries: list[Entry], results: Path) -> list[str]:
    """A line per run: done or todo, its env steps, and why an unfinished one cannot go on from here (its
    checkpoint, or its finished curriculum source's parameters, are not in ``results``)."""
    lines = []
    width = max((len(e.name) for e in entries), default=0)
    by_name = {e.name: e for e in entries}
    for e in entries:
        meta = progress(results / e.name) or {"env_steps": 0}
        done = finished(results / e.name, e)
        steps = f"{meta['env_steps']:>12,} / {e.cfg.learner.total_steps:,} env steps"
        line = f"{'done' if done else 'todo'}  {e.name:{width}s} {steps}"
        if not done and _stranded(results / e.name):
            line += f"  (its {runs.PORTABLE} is not here)"
        elif not done and e.source is not None and not (results / e.name / runs.PORTABLE).is_file():
            source = results / e.source
            if source_finished(source, e.source, by_name) and runs.params_file(source) is None:
                line += f"  (its start, {source / runs.PARAMS}, is not here)"
        lines.append(line)
    return lines


def carry_paths(
    entries: list[Entry], results: Path, limit_bytes: int = CARRY_LIMIT, max_paths: int = CARRY_PATHS
) -> list[Path]:
    """The checkpoints the next ``train`` call needs, in the order it would take them: per unfinished run of
    ``entries`` its own ``results/<run>/portable.npz`` where it has one (it continues from it), else, for a
    curriculum run whose source is finished, the source's parameters alone (``params.npz``, written from its
    checkpoint here if need be: a third of its size, and all the run starts from); each path once. Stops
    before the paths' total size would pass ``limit_bytes`` or their number ``max_paths``, saying so on stderr,
    as it does for a checkpoint that is needed but not on this machine."""

    def note(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    wanted: list[Path] = []
    by_name = {e.name: e for e in entries}
    for entry in entries:
        folder = results / entry.name
        if finished(folder, entry):
            continue
        if (folder / runs.PORTABLE).is_file():
            wanted.append(folder / runs.PORTABLE)
            continue
        if _stranded(folder):
            note(f"{entry.name}: {folder / runs.PORTABLE} is not on this machine; a call skips the run without it")
            continue
        if entry.source is None:
            continue  # a new run: nothing to carry
        source = results / entry.source
        if not source_finished(source, entry.source, by_name):
            continue  # it waits for its source, which trains first
        if not (source / runs.PARAMS).is_file() and (source / runs.PORTABLE).is_file():
            runs.save_params_only(source / runs.PORTABLE, source / runs.PARAMS)  # unpacked before params.npz
            note(f"{entry.name}: wrote {source / runs.PARAMS} (its start: {entry.source}'s parameters alone)")
        if (source / runs.PARAMS).is_file():
            wanted.append(source / runs.PARAMS)
        else:
            note(f"{entry.name}: {source / runs.PORTABLE} (its start) is not on this machine; the run waits for it")
    wanted = list(dict.fromkeys(wanted))
    kept, total = [], 0
    for i, path in enumerate(wanted):
        size = path.stat().st_size
        if len(kept) == max_paths or total + size > limit_bytes:
            left = len(wanted) - i
            note(
                f"carry: {len(kept)} checkpoints ({total / 2**20:.1f} MiB) of {len(wanted)}; the limit "
                f"({limit_bytes / 2**20:g} MiB, {max_paths} paths) leaves {left} for a later call, from {path}"
            )
            break
        kept.append(path)
        total += size
    return kept


# ----- one call on the GPU --------------------------------------------------------------------------
def _prepare(entry: Entry, results: Path, work: Path) -> Path | None:
    """Copy ``results/<run>`` into the work folder; the folder to resume, or None for a new run. ValueError
    where the manifest now asks for a run other than the one saved (a field outside ``driver.RESUMABLE``)."""
    src, dst = results / entry.name, work / entry.name
    shutil.rmtree(dst, ignore_errors=True)  # results/ is the truth; a work folder left by an earlier call is not
    if not (src / runs.PORTABLE).is_file():
        return None
    saved = config.read(src / "config.json")
    driver.resumed_config(
        saved, dataclasses.replace(entry.cfg, run=dataclasses.replace(entry.cfg.run, out=saved.run.out))
    )
    dst.mkdir(parents=True)
    for name in FILES:
        if (src / name).is_file():
            shutil.copy2(src / name, dst / name)
    return dst


def _out(entry: Entry, folder: Path):
    return dataclasses.replace(entry.cfg.run, out=folder)


def _size(folder: Path) -> int:
    return sum((folder / n).stat().st_size for n in FILES if (folder / n).is_file())


def _blocked(entry: Entry, results: Path, scratch: Path, touched: dict, by_name: dict) -> tuple[str | None, Entry]:
    """(why this unfinished run cannot start in this call, or None; the entry as it would start: a curriculum
    run's ``init_from`` set to its source). ``touched``: the runs trained so far in this call."""
    folder = results / entry.name
    stranded = _stranded(folder)
    if stranded:  # training it from scratch would throw away what results/ records
        return (
            f"{entry.name}: skipped, not restarted: results/ records update {stranded['update']} but "
            f"{folder / runs.PORTABLE} is not here; carry it (train/campaign.py --carry)"
        ), entry
    if entry.source is None:
        return None, entry
    here = touched.get(entry.source, {}).get("finished")  # finished earlier in this call
    source = scratch / entry.source if here else results / entry.source
    if not (here or source_finished(source, entry.source, by_name)):
        return f"{entry.name}: waits for {entry.source} to finish (its parameters start it)", entry
    if not here and not (folder / runs.PORTABLE).is_file() and runs.params_file(source) is None:
        return (
            f"{entry.name}: waits for {source / runs.PARAMS}: {entry.source} is finished but its "
            "parameters (they start this run) are not here; carry them (train/campaign.py --carry)"
        ), entry
    return None, entry._replace(cfg=_set(entry.cfg, "run.init_from", source))


AHEAD_THREAD = "prepare "
"""The name of a compile-ahead thread (``_Ahead``) begins so, and the run's name ends it."""


def compiling_ahead() -> list[threading.Thread]:
    """The compile-ahead threads still compiling: a call whose budget ended before the next run's programs
    were ready leaves one (a daemon thread)."""
    return [t for t in threading.enumerate() if t.name.startswith(AHEAD_THREAD) and t.is_alive()]


class _Ahead:
    """The next run's programs compiled in a background thread (``driver.prepare``) while a run trains: on a
    GPU the foreground run keeps the device busy and compiling is host work, so a call of several runs stops
    paying each one's compilation (about half of a ladder call's time on an H100, 2026-12-22) in sequence."""

    def __init__(self, name: str, cfg: Config):
        self.name, self.programs, self.error = name, None, None
        self.thread = threading.Thread(target=self._work, args=(cfg,), name=f"{AHEAD_THREAD}{name}", daemon=True)
        self.thread.start()

    def _work(self, cfg: Config) -> None:
        try:
            self.programs = driver.prepare(cfg)
        except Exception as err:  # noqa: BLE001 -- reported when taken; the run then compiles as it starts
            self.error = err

    def take(self) -> driver.Programs | None:
        """The programs, once compiled (waits); None, said, where compiling them failed."""
        self.thread.join()
        if self.error is not None:
            print(
                f"{self.name}: compiling ahead failed ({type(self.error).__name__}: {self.error}); "
                "it compiles as it starts",
                flush=True,
            )
        return self.programs


def train(
    entries: list[Entry],
    budget: float,
    results: Path,
    bundle_out: Path,
    work: Path | None = None,
    compile_ahead: bool = True,
) -> list[Path]:
    """Train the unfinished runs in order for ``budget`` seconds of wall clock; the bundle files written
    (none: nothing was left to do). ``compile_ahead``: while a run trains, compile the next one's programs in
    a background thread (``_Ahead``), and compile the call's first run's programs side by side before it
    starts (``driver.prepare``; off: each program as the run first calls it); the runs train the same either
    way. A run that raises is reported, its error kept in the call's record (``results/calls.jsonl``), and the
    call goes on: what it saved is bundled.
    After each run ends, the runs ended so far are bundled too (``bundle-<time>-sofar<k>[-<i>of<n>].tar``, the
    call's record marked ``interim``): a device machine kills a command at its limit with no signal first, and
    then these are what comes back. The final bundles replace them (each interim set is deleted once the next
    is written)."""
    deadline = time.monotonic() + budget
    started = datetime.now(UTC)
    scratch = Path(tempfile.mkdtemp(prefix="campaign-")) if work is None else work
    touched: dict[str, dict[str, Any]] = {}
    estimate = 0
    by_name = {e.name: e for e in entries}
    held = 0  # unfinished runs this call leaves alone: no checkpoint here, or a source to wait for
    ahead: _Ahead | None = None
    interim: list[Path] = []  # the bundles of the runs ended so far, until the final ones replace them

    def record(so_far: bool = False) -> dict[str, Any]:
        """The call's record (``results/calls.jsonl``); ``so_far``: marked ``interim``, runs may still follow."""
        call = {
            "started": started.isoformat(timespec="seconds"),
            "budget_s": budget,
            "used_s": round(budget - (deadline - time.monotonic()), 1),
            "device": _device(),
            "compile_ahead": compile_ahead,
            "runs": dict(touched),
        }
        return {**call, "interim": True} if so_far else call

    try:
        for i, entry in enumerate(entries):
            folder = results / entry.name
            if finished(folder, entry):
                continue
            why, entry = _blocked(entry, results, scratch, touched, by_name)
            if why is not None:
                print(why, flush=True)
                held += 1
                continue
            if deadline - time.monotonic() < START_MARGIN * budget:  # a run's set-up (compiling) needs time
                break
            need = max(estimate, _size(folder))
            if len(_pack([*(_size(scratch / n) for n in touched), need])) > MAX_PARTS:
                print(f"{entry.name}: its files would not fit this call's bundles; left for the next call", flush=True)
                break
            resume = _prepare(entry, results, scratch)
            run_dir = resume or scratch / entry.name
            cfg = dataclasses.replace(entry.cfg, run=_out(entry, run_dir))
            programs = ahead.take() if ahead is not None and ahead.name == entry.name else None
            from_ahead = programs is not None
            ahead = None
            if compile_ahead:
                if programs is None:  # the call's first run: its programs side by side, waited for now
                    programs = _Ahead(entry.name, cfg).take()
                now = {**touched, entry.name: {"finished": True}}
                upcoming = _next_run(entries[i + 1 :], results, scratch, now, by_name)
                if upcoming is not None:
                    ahead = _Ahead(upcoming.name, dataclasses.replace(upcoming.cfg, run=_out(upcoming, None)))
            try:
                outcome = driver.run(cfg, resume=resume, deadline=deadline, programs=programs)
            except Exception as err:  # noqa: BLE001 -- one run's fault (out of memory, say) must not lose the others
                traceback.print_exc()
                why = f"{type(err).__name__}: {err}"
                print(f"{entry.name}: failed ({why}); the call bundles what it saved and goes on", flush=True)
                touched[entry.name] = {"finished": False, "error": why[:500], **(progress(run_dir) or {})}
            else:
                touched[entry.name] = {"finished": outcome.finished, **(progress(run_dir) or {})}
                if programs is not None:
                    touched[entry.name]["compiled_ahead_s" if from_ahead else "prepared_s"] = round(
                        programs.compile_s, 1
                    )
                estimate = max(estimate, _size(run_dir))
                if outcome.signal is not None:
                    break
            interim = _write_interim(scratch, touched, record(so_far=True), bundle_out, started, interim)
        if not touched:
            if held:
                print(f"nothing trained: the {held} unfinished runs wait (above)", flush=True)
            else:
                print("nothing left to train: every run of the manifest is finished", flush=True)
            return []
        paths = write_bundle(scratch, list(touched), record(), bundle_out, started)
        _remove(interim)
        return paths
    finally:  # after the bundle: a compile ahead whose run did not start may finish, up to the deadline
        if ahead is not None and ahead.thread.is_alive():
            ahead.thread.join(timeout=max(0.0, deadline - time.monotonic()))
            if ahead.thread.is_alive():
                print(f"{ahead.name}: left compiling ahead (a daemon thread) at the call's end", flush=True)
        if work is None:
            shutil.rmtree(scratch, ignore_errors=True)


def _next_run(entries: list[Entry], results: Path, scratch: Path, touched: dict, by_name: dict) -> Entry | None:
    """The first of ``entries`` that a call would start next, given the runs ``touched`` so far (the one
    training now counted as finished): what ``_Ahead`` compiles. A guess: if that run stops early or a size
    limit ends the call first, the compiling was for nothing, nothing else."""
    for entry in entries:
        if finished(results / entry.name, entry):
            continue
        why, entry = _blocked(entry, results, scratch, touched, by_name)
        if why is None:
            return entry
    return None


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}: {getattr(d, 'device_kind', '')}"


def _pack(sizes: list[int]) -> list[list[int]]:
    """Indices of ``sizes`` in bundle parts of at most ``BUNDLE_LIMIT`` bytes (less a margin), in order."""
    parts: list[list[int]] = [[]]
    used = 0
    for i, size in enumerate(sizes):
        if parts[-1] and used + size > BUNDLE_LIMIT - 2**16:
            parts.append([])
            used = 0
        parts[-1].append(i)
        used += size
    return parts


def _write_interim(work: Path, touched: dict, call: dict, out: Path, when: datetime, before: list[Path]) -> list[Path]:
    """The bundles of the runs ``touched`` so far (``write_bundle``'s, tagged ``sofar<k>``, plain tar: gzip gains
    a few percent on checkpoints at 13 MiB/s, seconds per rewrite); then ``before``, the previous such set,
    deleted. Returns the new set."""
    paths = write_bundle(work, list(touched), call, out, when, tag=f"sofar{len(touched)}", compress=False)
    _remove([p for p in before if p not in paths])
    return paths


def _remove(paths: list[Path]) -> None:
    for p in paths:
        p.unlink(missing_ok=True)


def write_bundle(
    work: Path, names: list[str], call: dict, out: Path, when: datetime, tag: str = "", compress: bool = True
) -> list[Path]:
    """``out/bundle-<UTC time>[-<tag>].tar.gz`` (``-<i>of<n>`` where the runs need parts; ``.tar`` unless
    ``compress``): ``<run>/<file>`` for each run of ``names`` (a run whole in one part) and ``call.json``."""
    out.mkdir(parents=True, exist_ok=True)
    parts = _pack([_size(work / n) for n in names])
    stamp = when.strftime("%Y%m%dT%H%M%SZ") + (f"-{tag}" if tag else "")
    paths = []
    for i, part in enumerate(parts):
        suffix = "" if len(parts) == 1 else f"-{i + 1}of{len(parts)}"
        name = f"bundle-{stamp}{suffix}.tar" + (".gz" if compress else "")
        paths.append(_write_part(work, [names[j] for j in part], call, out / name))
    return paths


def _write_part(work: Path, names: list[str], call: dict, path: Path) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    with tarfile.open(tmp, "w:gz" if path.suffix == ".gz" else "w") as tar:
        for name in names:
            for f in FILES:
                if (work / name / f).is_file():
                    tar.add(work / name / f, arcname=f"{name}/{f}")
        data = json.dumps(runs.plain(call), indent=1).encode()
        info = tarfile.TarInfo("call.json")
        info.size, info.mtime = len(data), int(time.time())
        tar.addfile(info, io.BytesIO(data))
    tmp.replace(path)
    size = path.stat().st_size
    if size > BUNDLE_LIMIT:
        print(f"warning: {path} is {size / 2**20:.1f} MiB, past the {BUNDLE_LIMIT / 2**20:.0f} MiB a lease returns")
    print(
        f"wrote {path} ({size / 2**20:.2f} MiB, {len(names)} runs); on the CPU: "
        f"python train/campaign.py --unpack {path.name}",
        flush=True,
    )
    return path


# ----- back on the CPU ------------------------------------------------------------------------------
ARCHIVE = "archive"
"""``results/archive/<run>-<UTC time>/``: a run's folder that ``rerun`` moved aside (the report and the status read
only ``results/<run>/``)."""


def rerun(names: list[str], results: Path, entries: list[Entry]) -> list[Path]:
    """Move each run ``names`` of ``entries`` aside to ``results/archive/<run>-<UTC time>/`` so that the next
    ``train`` call trains it again from scratch: for a finished curriculum source whose parameters no machine has
    any more (they were not committed), which strands its curriculum runs. Returns the archive folders.
    ValueError naming a run the manifest does not have or ``results`` does not hold, before anything moves."""
    known = {e.name for e in entries}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"rerun: not runs of the manifest: {unknown}")
    missing = [n for n in names if not (results / n).is_dir()]
    if missing:
        raise ValueError(f"rerun: no folder in {results} for {missing}")
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    moved = []
    for name in dict.fromkeys(names):  # a name given twice moves once
        dst = results / ARCHIVE / f"{name}-{stamp}"
        for k in itertools.count(2):  # archived in the same second before: a new folder, never one inside it
            if not dst.exists():
                break
            dst = results / ARCHIVE / f"{name}-{stamp}-{k}"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(results / name, dst)
        moved.append(dst)
    return moved


def unpack(bundle: Path, results: Path) -> list[str]:
    """Update ``results/`` from a bundle: each run's files where the bundle is at least as far on as
    ``results/`` (an older bundle never rolls a run back; ``results/`` without the checkpoint counts by its
    ``progress.json``), ``progress.json`` written from the bundle's checkpoint (a bundle without one leaves the
    run as it is); the call appended to ``results/calls.jsonl``. Returns the runs updated. ValueError for a
    member that is not ``<run>/<file>`` of a run's files."""
    with tarfile.open(bundle, "r:*") as tar:
        members = {}
        for m in tar.getmembers():
            parts = Path(m.name).parts
            ok = m.isfile() and (parts == ("call.json",) or (len(parts) == 2 and parts[1] in FILES))
            if not ok or ".." in parts or Path(m.name).is_absolute():
                raise ValueError(f"{bundle}: {m.name!r} is not a campaign bundle's file")
            members[m.name] = tar.extractfile(m).read()
    call = json.loads(members.pop("call.json", b"{}"))
    updated = []
    for name in sorted({Path(k).parts[0] for k in members}):
        with tempfile.TemporaryDirectory() as tmp:
            new = Path(tmp)
            for key, data in members.items():
                if Path(key).parts[0] == name:
                    (new / Path(key).name).write_bytes(data)
            if not (new / runs.PORTABLE).is_file():
                print(f"{name}: the bundle holds no {runs.PORTABLE} of it; kept the results'", flush=True)
                continue
            old, got = progress(results / name), _counters(new / runs.PORTABLE)
            if old is not None and got["update"] < old["update"]:
                print(f"{name}: the bundle is not further on than {results / name}; kept the results'", flush=True)
                continue
            runs.write_json(new / PROGRESS, got)  # from the checkpoint, whatever the bundle's copy says
            dst = results / name
            dst.mkdir(parents=True, exist_ok=True)
            for f in FILES:
                if (new / f).is_file():
                    shutil.copy2(new / f, dst / (f + ".tmp"))
                    (dst / (f + ".tmp")).replace(dst / f)  # atomic per file
            if (dst / "eval.json").is_file():  # finished: its parameters alone, what a curriculum carries
                runs.save_params_only(dst / runs.PORTABLE, dst / runs.PARAMS)
            updated.append(name)
            print(f"{name}: update {got['update']} ({got['env_steps']:,} env steps)", flush=True)
    if call:
        _log_call(results / CALLS, {"bundle": bundle.name, **call})
    return updated


def _log_call(path: Path, row: dict[str, Any]) -> None:
    """Append the call's record to ``path`` once (a call's parts share it), or put it in place of the same
    call's ``interim`` record (one written before the call's last runs ended)."""
    logged = runs.read_rows(path) if path.is_file() else []
    same = [i for i, c in enumerate(logged) if c.get("started") == row.get("started")]
    if not same:
        path.parent.mkdir(parents=True, exist_ok=True)
        runs.append_row(path, row)
    elif logged[same[0]].get("interim") and (not row.get("interim") or len(row["runs"]) > len(logged[same[0]]["runs"])):
        logged[same[0]] = row
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(json.dumps(runs.plain(r)) + "\n" for r in logged))
        tmp.replace(path)


# ----- the report -----------------------------------------------------------------------------------
def _stat(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread (std) over seeds of ``key`` per row."""
    y = np.array([[np.nan if v is None else v for v in np.atleast_1d(r[key])] for r in rows], float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(y, 1), np.nanstd(y, 1)


OUTCOMES = ("success_rate", "draw")
"""The outcome rate a figure and the table show, the first of these an evaluation has: coverage's and formation's
success; soccer's draw rate (its periodic evaluation is greedy self-play, so ``goal_red`` and ``goal_blue`` are the
same policy's and ``1 - draw`` is the share of games someone scored in)."""


def _outcome(rows: list[dict]) -> str:
    """The evaluation's outcome rate (``OUTCOMES``); else its first key that is not a count or reward."""
    for key in OUTCOMES:
        if key in rows[0]:
            return key
    skip = {"update", "env_steps", "episodes", "reward_per_step", "episode_length"}
    return next(k for k in rows[0] if k not in skip)


def _loadable(folder: Path) -> bool:
    """Whether ``restore.load_seeds`` finds parameters in a run folder (an exact or portable checkpoint, or the
    parameters alone)."""
    return runs.params_file(folder) is not None or runs.Checkpoints.has_any(folder)


def _runs(results: Path) -> list[tuple[str, Config]]:
    folders = sorted(p for p in results.iterdir() if (p / "config.json").is_file()) if results.is_dir() else []
    return [(p.name, config.read(p / "config.json")) for p in folders]


PANEL_H = 3.6
"""Inches of a report figure's panels; its legend, below them, adds its own rows."""


def report(results: Path, out: Path) -> list[Path]:
    """Every campaign figure and the final table from ``results/`` into ``out``: per scene and size, the
    periodic greedy evaluation (outcome rate and reward per step, against env steps and against training
    episodes; mean and spread over seeds, one line per network) and the training reward per step; then
    ``table.md`` and ``table.json``. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    groups: dict[str, list[tuple[str, Config]]] = {}
    for name, cfg in _runs(results):
        groups.setdefault(_size_of(name), []).append((name, cfg))
    written, table = [], []
    for group, members in groups.items():
        fig, axes = plt.subplots(1, 5, figsize=(22, PANEL_H))
        colours = plt.get_cmap("tab10" if len(members) <= 10 else "tab20")
        for k, (name, cfg) in enumerate(members):
            folder = results / name
            head = head_start(results, cfg)
            label, colour = _line_label(name, cfg, head), colours(k % colours.N)  # one colour a run in every panel
            offset = head or {"env_steps": 0.0, "episodes": 0.0}
            ev = runs.read_rows(folder / "eval.jsonl") if (folder / "eval.jsonl").is_file() else []
            train = runs.read_metrics(folder) if (folder / "metrics.jsonl").is_file() else []
            if ev:
                key = _outcome(ev)
                for ax, (x_key, y_key) in zip(
                    axes[:4], itertools.product(("env_steps", "episodes"), (key, "reward_per_step")), strict=True
                ):
                    x = _stat(ev, x_key)[0] if x_key == "episodes" else np.array([r[x_key] for r in ev], float)
                    _band(ax, x + offset[x_key], *_stat(ev, y_key), label, colour)
                    ax.set(xlabel=x_key.replace("_", " "), title=f"greedy eval: {y_key}")
            if train:
                x = np.array([r["env_steps"] for r in train], float) + offset["env_steps"]
                _band(axes[4], x, *_stat(train, "reward_per_step"), label, colour)
                axes[4].set(xlabel="env steps", title="training reward_per_step")
            table.append({**_table_row(name, cfg, folder, ev), "head_start": head})
        # one legend for the five panels, below them: in each panel it hid the curves once a size had many runs
        lines = {}  # every run once, whichever panels it has lines in
        for ax in axes:
            for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
                lines.setdefault(text, handle)
        if lines:
            fig.legend(list(lines.values()), list(lines), loc="lower center", ncol=3, fontsize=8, frameon=False)
        legend_h = 0.2 * -(-len(lines) // 3)  # inches: a row of the legend per three runs
        fig.set_size_inches(22, PANEL_H + legend_h)
        fig.suptitle(f"{group}: mean and spread (std) over seeds")
        fig.tight_layout(rect=(0, legend_h / (PANEL_H + legend_h), 1, 1))
        path = out / f"{group}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    runs.write_json(out / "table.json", {"runs": table})
    (out / "table.md").write_text(_markdown(table))
    return [*written, out / "table.json", out / "table.md"]


VERSUS_KEYS = ("win", "loss", "draw", "reward_per_step")


def versus_report(results: Path, out: Path, episodes: int = 64, seed: int = 7) -> list[Path]:
    """Every soccer run of ``results/`` against each of ``evaluate.OPPONENTS`` (uniformly random actions,
    the scripted team): each seed's final parameters play ``episodes`` greedy episodes as red and as many as
    blue (``evaluate.versus_seeds``, key ``seed``); win, loss and draw rates and the team's reward per step,
    mean and spread (std) over seeds, beside each opponent's reference game (its team against random play,
    the same for every seed and played once). Writes ``versus.json`` and ``versus.md`` into ``out``; returns
    them (none where ``results/`` has no soccer run)."""
    import jax

    from swarm_mjx import evaluate, restore

    rows = []
    for name, cfg in _runs(results):
        if cfg.env.scene != "soccer":
            continue
        if not _loadable(results / name):
            print(
                f"{name}: left out of the versus table: neither {runs.PORTABLE} nor {runs.PARAMS} of it is here",
                flush=True,
            )
            continue
        env, network, params, cfg = restore.load_seeds(results / name)
        meta = progress(results / name) or {"env_steps": 0}
        row: dict[str, Any] = {"run": name, "seeds": cfg.run.num_seeds, "env_steps": meta["env_steps"]}
        for opponent in evaluate.OPPONENTS:
            games, reference = evaluate.versus_seeds(env, network, params, jax.random.PRNGKey(seed), opponent, episodes)
            row[opponent] = {
                k: {"mean": float(np.mean([g[k] for g in games])), "std": float(np.std([g[k] for g in games]))}
                for k in VERSUS_KEYS
            }
            row[opponent]["reference"] = {k: reference[k] for k in VERSUS_KEYS}
        rows.append(row)
    if not rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    runs.write_json(out / "versus.json", {"episodes_per_colour": episodes, "key": seed, "runs": rows})

    def cell(games: dict) -> str:
        return " / ".join(f"{games[k]['mean']:.2f} ± {games[k]['std']:.2f}" for k in ("win", "loss"))

    def ref(games: dict) -> str:
        return " / ".join(f"{games['reference'][k]:.2f}" for k in ("win", "loss"))

    lines = [
        f"Greedy play, {episodes} episodes as red and {episodes} as blue, win / loss (mean ± std over seeds); "
        "the reference is the opponent's team against random play.",
        "",
        "| run | seeds | env steps | vs random | vs scripted | reference: random vs random | scripted vs random |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['seeds']} | {r['env_steps']:,} | {cell(r['random'])} | {cell(r['scripted'])} "
            f"| {ref(r['random'])} | {ref(r['scripted'])} |"
        )
    (out / "versus.md").write_text("\n".join(lines) + "\n")
    return [out / "versus.json", out / "versus.md"]


def blocks_report(results: Path, out: Path, episodes: int = 16, seed: int = 11) -> list[Path]:
    """Every run of ``results/`` with per-head attention weights and its parameters here: its learned graph's block
    structure (``swarm_mjx.blocks``: the weight an agent gives itself, its own group and the other groups, and the
    exact zeros of each, per hop), over ``episodes`` greedy episodes a seed (key ``seed``, the same for every
    run), mean and spread over seeds. Writes ``blocks.json`` and ``blocks.md`` into ``out``; returns them (none
    where no run qualifies)."""
    import jax

    from swarm_mjx import blocks, restore

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    rows = []
    for name, cfg in _runs(results):
        if not _loadable(results / name):
            print(f"{name}: left out of the blocks table: neither {runs.PORTABLE} nor {runs.PARAMS} of it is here")
            continue
        env, network, params, cfg = restore.load_seeds(results / name)
        per_seed = blocks.measure(env, network, blocks.seed_params(params, cfg.run.num_seeds), keys)
        if per_seed is None:
            print(f"{name}: left out of the blocks table: its network has no per-head attention weights")
            continue
        meta = progress(results / name) or {"env_steps": 0}
        rows.append(
            {"run": name, "seeds": cfg.run.num_seeds, "env_steps": meta["env_steps"], **blocks.summarise(per_seed)}
        )
    if not rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    runs.write_json(out / "blocks.json", {"episodes_per_seed": episodes, "key": seed, "runs": rows})
    head = (
        f"Greedy play, {episodes} episodes a seed (env 0's weights each step), mean ± std over seeds: the weight a row "
        "gives the agent itself, the other agents of its group (formation's sub-team at the episode's end, soccer's "
        "team) and the other groups, per entry, and the fraction of exact zeros (swarm_mjx.blocks)."
    )
    (out / "blocks.md").write_text(head + "\n\n" + blocks.markdown(rows))
    return [out / "blocks.json", out / "blocks.md"]


def transfer_report(
    results: Path, out: Path, sizes: list[int], episodes: int = 64, seed: int = 11, scene: str = "coverage"
) -> list[Path]:
    """Every ``scene`` run of ``results/`` played without retraining at each of ``sizes`` (the network does not
    depend on n; the paper plays its n = 30 coverage policies at 10, 60 and 120): each seed's final parameters,
    ``episodes`` greedy episodes (``evaluate.at_size``, the seeds in one program, key ``seed`` for every run
    alike, as ``scripts/transfer_eval.py``), success rate and reward per step per seed and their mean and
    spread. Writes ``transfer.json`` and ``transfer.md`` into ``out``; returns them (none where ``results/`` has
    no such run).

    Each run's scores are also kept in its own folder (``results/<run>/transfer.json``, committed with it): a
    finished run's parameters are not kept once no later run needs them, and the table then takes that run's
    scores from there (marked in ``transfer.md``), for the sizes, episodes and key it was scored with."""
    from swarm_mjx import evaluate, restore

    if not sizes or min(sizes) < 1 or episodes < 1:
        raise ValueError(f"transfer sizes and episodes must be >= 1; got sizes {sizes}, episodes {episodes}")
    rows, kept_rows = [], set()
    for name, cfg in _runs(results):
        if cfg.env.scene != scene:
            continue
        kept_file = results / name / TRANSFER
        kept = runs.read_json(kept_file) if kept_file.is_file() else {}
        if (kept.get("episodes"), kept.get("key")) != (episodes, seed):  # none, or scored otherwise: not comparable
            kept = {"episodes": episodes, "key": seed, "sizes": {}}
        meta = progress(results / name) or {"env_steps": 0}
        row: dict[str, Any] = {"run": name, "trained_n": cfg.env.n_agents, "env_steps": meta["env_steps"]}
        if not _loadable(results / name):
            if kept.get("env_steps") != meta["env_steps"] or not all(str(n) in kept["sizes"] for n in sizes):
                print(f"{name}: left out of the transfer table: neither {runs.PORTABLE} nor {runs.PARAMS} is here")
                continue
            row.update({str(n): kept["sizes"][str(n)] for n in sizes})
            kept_rows.add(name)
        else:
            _, network, params, cfg = restore.load_seeds(results / name)
            for n in sizes:
                scores = evaluate.at_size(cfg.env, n, network, params, seed, episodes)
                row[str(n)] = {
                    k: np.asarray(scores[k], np.float64).tolist() for k in ("success_rate", "reward_per_step")
                }
            if kept.get("env_steps") != meta["env_steps"]:
                kept["sizes"] = {}  # trained on since: the earlier sizes' scores are of other parameters
            kept["env_steps"] = meta["env_steps"]
            kept["sizes"].update({str(n): row[str(n)] for n in sizes})
            runs.write_json(kept_file, kept)
        rows.append(row)
        print(f"{name}: " + ", ".join(f"n = {n} {np.mean(row[str(n)]['success_rate']):.2f}" for n in sizes))
    if not rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    runs.write_json(out / "transfer.json", {"scene": scene, "episodes": episodes, "key": seed, "runs": rows})
    lines = [
        f"{scene}: greedy success without retraining, {episodes} episodes a seed and size (mean ± std over seeds).",
        "",
        "| run | trained at n | env steps | " + " | ".join(f"n = {n}" for n in sizes) + " |",
        "|---|---|---|" + "---|" * len(sizes),
    ]
    for r in rows:
        cells = (f"{np.mean(r[str(n)]['success_rate']):.2f} ± {np.std(r[str(n)]['success_rate']):.2f}" for n in sizes)
        mark = " *" if r["run"] in kept_rows else ""
        lines.append(f"| {r['run']}{mark} | {r['trained_n']} | {r['env_steps']:,} | " + " | ".join(cells) + " |")
    if kept_rows:
        lines += ["", f"\\* scored when its parameters were here, from `results/<run>/{TRANSFER}`."]
    (out / "transfer.md").write_text("\n".join(lines) + "\n")
    return [out / "transfer.json", out / "transfer.md"]


def _size_of(name: str) -> str:
    """A run's figure: ``<scene>-<n>``, the start of its name (labels such as ``sparse-entity-dense`` and tags
    have dashes of their own)."""
    return "-".join(name.split("-", 2)[:2])


def head_start(results: Path, cfg: Config) -> dict[str, float] | None:
    """What a curriculum run trained on before it started: ``env_steps`` and ``episodes`` (mean over seeds)
    of the runs it continues, every earlier size, found in ``results`` by the folder name of each
    ``run.init_from``; zeros for a run from scratch, None where an earlier run is not in ``results`` (its
    steps unknown). A curriculum's cost to success is its own steps plus these."""
    total = {"env_steps": 0.0, "episodes": 0.0}
    seen: set[str] = set()
    while cfg.run.init_from is not None:
        name = Path(cfg.run.init_from).name
        folder = results / name
        meta = progress(folder)
        if name in seen or meta is None or not (folder / "config.json").is_file():
            return None
        seen.add(name)
        total["env_steps"] += float(np.mean(meta["env_steps"]))
        total["episodes"] += float(np.mean(meta["episodes"]))
        cfg = config.read(folder / "config.json")
    return total


def _line_label(name: str, cfg: Config, head: dict[str, float] | None) -> str:
    """A run's line in its size's figure: its name less the size (``sparse-nlr0.1-cur``), so that runs that differ
    only in a tag or a set value (one network label) stay apart; a curriculum says where its axes start."""
    label = name[len(_size_of(name)) + 1 :] or cfg.network.label
    if cfg.run.init_from is not None:  # a curriculum: its axes count the earlier sizes' training
        label += " (earlier sizes' steps included)" if head else " (its earlier sizes not in results/: from 0)"
    return label


def _band(ax, x, mean, std, label: str, colour) -> None:
    ax.plot(x, mean, label=label, color=colour)
    ax.fill_between(x, mean - std, mean + std, alpha=0.25, color=colour)


SUCCESS_LEVELS = (0.5, 0.8)
"""The success rates whose first reaching the table reports (issue 16's ladder: env steps to 50% and 80%)."""


def steps_to(ev: list[dict], level: float, key: str = "success_rate") -> int | None:
    """The env steps of the first periodic evaluation whose ``key``, averaged over seeds, is at least
    ``level``; None if none is."""
    if not ev:
        return None
    mean, _ = _stat(ev, key)
    return next((int(r["env_steps"]) for r, m in zip(ev, mean, strict=True) if m >= level), None)


def train_seconds_to(train: list[dict], env_steps: int | None) -> float | None:
    """Seconds of training to ``env_steps``: the updates up to the first one with at least that many, times the
    run's median ``update_time`` (``metrics.jsonl``), so without compiling (in the foreground in one run, ahead in
    another, in each call anew) and evaluations, and comparable across runs and calls; 0 for none (the
    evaluation before training), None where ``env_steps`` is None, no update reached it or the log has no update
    times (runs before 2026-12-21)."""
    if env_steps is None:
        return None
    if env_steps <= 0:
        return 0.0
    times = [r["update_time"] for r in train if r.get("update_time") is not None]
    updates = next((i + 1 for i, r in enumerate(train) if r["env_steps"] >= env_steps), None)
    return None if updates is None or not times else updates * float(np.median(times))


def _table_row(name: str, cfg: Config, folder: Path, ev: list[dict]) -> dict[str, Any]:
    meta = progress(folder) or {"env_steps": 0}
    row = {
        "run": name,
        "seeds": cfg.run.num_seeds,
        "env_steps": meta["env_steps"],
        "total_steps": cfg.learner.total_steps,
    }
    if ev:
        row["outcome"] = _outcome(ev)
        for k in (row["outcome"], "reward_per_step"):
            mean, std = _stat(ev[-1:], k)
            row[k] = {"mean": float(mean[0]), "std": float(std[0])}
        if row["outcome"] == "success_rate":  # this size's own env steps; the head start is the table's too
            row["steps_to"] = {str(level): steps_to(ev, level) for level in SUCCESS_LEVELS}
            train = runs.read_metrics(folder) if (folder / "metrics.jsonl").is_file() else []
            row["seconds_to"] = {k: train_seconds_to(train, v) for k, v in row["steps_to"].items()}  # its own size
    if (folder / "eval.json").is_file():
        row["final_eval_seed0"] = runs.read_json(folder / "eval.json")
    return row


def _markdown(table: list[dict]) -> str:
    """The table: per run, the last periodic greedy evaluation (mean ± std over seeds), the env steps to the
    first evaluation at 50% and 80% mean success (a curriculum run's own, then with its earlier sizes') and the
    seconds of training there (``train_seconds_to``: its own size's, on the GPUs of ``results/calls.jsonl``)."""
    levels = " / ".join(f"{level:.0%}" for level in SUCCESS_LEVELS)
    lines = [
        "| run | seeds | env steps | outcome (last greedy eval) | rate, mean ± std over seeds | reward/step "
        f"| env steps to {levels} mean success | training seconds to {levels} |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def cell(stat: dict | None) -> str:
        return "–" if stat is None else f"{stat['mean']:.3f} ± {stat['std']:.3f}"

    def reached(steps: int | None, head: float) -> str:
        if steps is None:
            return "not reached"
        return f"{steps:,}" + (f" ({steps + head:,.0f} in all)" if head > 0 else "")

    for r in table:
        key = r.get("outcome")
        head = r["head_start"]["env_steps"] if r.get("head_start") else 0  # a curriculum run's earlier sizes
        steps = f"{r['env_steps']:,} / {r['total_steps']:,}"
        if head > 0:  # a curriculum run (zeros: from scratch)
            steps += f" (+ {head:,.0f} at earlier sizes)"
        rate, reward = cell(r.get(key)), cell(r.get("reward_per_step"))
        to = " / ".join(reached(r["steps_to"][str(v)], head) for v in SUCCESS_LEVELS) if "steps_to" in r else "–"
        secs = r.get("seconds_to")
        sec = (
            " / ".join("–" if secs[str(v)] is None else f"{secs[str(v)]:.0f}" for v in SUCCESS_LEVELS) if secs else "–"
        )
        lines.append(f"| {r['run']} | {r['seeds']} | {steps} | {key or '–'} | {rate} | {reward} | {to} | {sec} |")
    return "\n".join(lines) + "\n"
