"""Reproduce the paper as a campaign of runs that finishes across short GPU leases.

python train/campaign.py --device-trim --manifest train/campaign-ladder.json   # on the CPU, before a GPU call
python train/campaign.py --budget 540 --manifest train/campaign-ladder.json --bundle-out $OUT   # on the GPU
python train/campaign.py --unpack bundle-20261215T220000Z.tar.gz                              # on the CPU
python train/campaign.py --status --manifest train/campaign.json                              # what is left
python train/campaign.py --rerun coverage-3-sparse --manifest train/campaign-ladder.json   # train it again
python train/campaign.py --report                              # figures and tables into docs/results/campaign/
python train/campaign.py --report --versus 64         # and each soccer run against random and scripted play
python train/campaign.py --report --blocks 16         # and each run's graph: attention within vs across groups
python train/campaign.py --report --transfer 10 60 120   # and each coverage run at other team sizes, no retraining

A --budget call trains the manifest's unfinished runs (smallest first) from results/ for that many seconds of
wall clock and writes its bundles (at most 16 MiB each) into --bundle-out; --unpack puts them into results/,
from where the next --budget call continues. Commit results/. The checkpoints (results/*/portable.npz, about
3 MB a seed) and a finished run's parameters alone (results/*/params.npz, about 1 MB a seed) are git-ignored but
for what a later call needs, which --unpack re-includes in results/.gitignore: the parameters of finished
curriculum sources and of each scene and network's best run (to ship), and the checkpoints of unfinished runs
(what is not committed stays on the machine that unpacks, and a later session's checkout lacks it); it names
with "git rm --cached" the ones committed earlier that no later call needs any more (a checkpoint stays tracked
when its run finishes, and every committed version of it stays in the history); each run's progress.json keeps
its counters. A GPU call carries every tracked file (64 MiB with the wheels): --device-trim untracks, for one
call, the committed checkpoints the next --budget call of --manifest does not need (it keeps at most
--carry-limit-mib MiB of them, in the order the call takes the runs); --device-untrim or the next --unpack
tracks them again (commit nothing in between). --carry prints the same checkpoints as a carry list (at most 7
paths), for checkpoints that are not committed. A run whose checkpoint did not travel is skipped, not restarted.
While a run trains, the call compiles the next run's programs in a background thread, and its first run's
programs side by side before it starts (--no-compile-ahead: each as the run first calls it); the runs train the
same either way, and compile_time vs compile_ahead_time in their metrics say what it spared. --rerun moves runs'
folders to results/archive/ so that the next call trains them from scratch: for a finished curriculum source whose
params.npz no machine has (before 2026-12-22 they were not committed).
See swarm_mjx/campaign.py."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from swarm_mjx import campaign

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--budget", type=float, help="seconds of wall clock to train for (compile included)")
    what.add_argument("--unpack", type=Path, nargs="+", help="bundles to put into --results")
    what.add_argument("--report", action="store_true", help="figures and tables from --results into --report-out")
    what.add_argument("--status", action="store_true", help="each run of --manifest: done or not, env steps")
    what.add_argument("--carry", action="store_true", help="the checkpoints the next --budget call needs, a line each")
    what.add_argument(
        "--device-trim",
        action="store_true",
        help="before a GPU call: untrack the committed checkpoints the next --budget call of --manifest does not "
        "need (at most --carry-limit-mib of them travel), so that the tree fits the call's 64 MiB",
    )
    what.add_argument(
        "--device-untrim", action="store_true", help="after the call: the index as committed (--unpack does it too)"
    )
    what.add_argument(
        "--rerun",
        nargs="+",
        metavar="RUN",
        help="runs of --manifest to train again from scratch: their folders move to results/archive/",
    )
    p.add_argument("--manifest", type=Path, default=HERE / "campaign.json", help="the grid (JSON)")
    p.add_argument("--results", type=Path, default=Path("results"), help="one folder per run (committed)")
    p.add_argument(
        "--carry-limit-mib",
        type=float,
        default=None,
        help=f"with --carry: MiB of checkpoints at most (default: {campaign.CARRY_LIMIT / 2**20:g}); with "
        f"--device-trim: MiB of them the tree keeps (default: {campaign.TRIM_LIMIT / 2**20:g}; a call carries 64)",
    )
    p.add_argument("--bundle-out", type=Path, default=Path("."), help="where --budget writes its bundle ($OUT)")
    p.add_argument("--work", type=Path, default=None, help="run folders while training (default: a temp folder)")
    p.add_argument(
        "--no-compile-ahead",
        dest="compile_ahead",
        action="store_false",
        help="with --budget: compile each program as a run first calls it (default: the next run's programs "
        "compile in a background thread while a run trains, the first run's side by side before it starts)",
    )
    p.add_argument("--report-out", type=Path, default=Path("docs/results/campaign"))
    p.add_argument(
        "--versus", type=int, metavar="EPISODES", help="with --report: soccer runs against random and scripted play"
    )
    p.add_argument(
        "--blocks", type=int, metavar="EPISODES", help="with --report: each run's graph within vs across groups"
    )
    p.add_argument(
        "--transfer",
        type=int,
        nargs="+",
        metavar="N",
        help="with --report: every coverage run played at these team sizes without retraining (the paper: 10 60 120)",
    )
    args = p.parse_args(argv)
    if args.blocks is not None and (not args.report or args.blocks < 1):
        p.error("--blocks EPISODES needs --report and EPISODES >= 1")
    if args.versus is not None and (not args.report or args.versus < 1):
        p.error("--versus EPISODES needs --report and EPISODES >= 1")
    if args.transfer is not None and (not args.report or min(args.transfer) < 1):
        p.error("--transfer N... needs --report and every N >= 1")
    try:
        if args.unpack or args.device_untrim:
            for path in campaign.untrim(args.results):
                print(f"tracked again: {path}", flush=True)
        if args.device_trim:
            limit = campaign.TRIM_LIMIT if args.carry_limit_mib is None else int(args.carry_limit_mib * 2**20)
            for path in campaign.trim_for_call(campaign.load_manifest(args.manifest), args.results, limit):
                print(f"untracked for the call: {path}", flush=True)
            mib = campaign.travelling_bytes(args.results) / 2**20
            print(f"the work tree now carries {mib:.1f} MiB to a call (its carried paths, e.g. .whl, come on top; "
                  "64 MiB in all); after the call: --device-untrim, or --unpack", flush=True)  # fmt: skip
        elif args.device_untrim:
            pass  # done above
        elif args.unpack:
            for bundle in args.unpack:
                campaign.unpack(bundle, args.results)
            paths = {m.resolve() for m in (args.manifest, *HERE.glob("campaign*.json")) if m.is_file()}
            manifests = [campaign.load_manifest(m) for m in sorted(paths)]  # --manifest's, and every one of train/
            kept = campaign.keep_needed(manifests, args.results)
            for path in kept:
                print(f"commit {path}: a later call needs it", flush=True)
            for path in campaign.tracked_unneeded(args.results, kept):
                print(f"git rm --cached {path}: no later call needs it (the file stays here)", flush=True)
        elif args.report:
            written = campaign.report(args.results, args.report_out)
            if args.versus is not None:
                written += campaign.versus_report(args.results, args.report_out, args.versus)
            if args.blocks is not None:
                written += campaign.blocks_report(args.results, args.report_out, args.blocks)
            if args.transfer is not None:
                written += campaign.transfer_report(args.results, args.report_out, args.transfer)
            for path in written:
                print(f"wrote {path}")
        elif args.rerun:
            for folder in campaign.rerun(args.rerun, args.results, campaign.load_manifest(args.manifest)):
                print(f"moved to {folder}; the next --budget call trains it from scratch", flush=True)
        elif args.carry:
            limit = campaign.CARRY_LIMIT if args.carry_limit_mib is None else int(args.carry_limit_mib * 2**20)
            for path in campaign.carry_paths(campaign.load_manifest(args.manifest), args.results, limit):
                print(path, flush=True)
        else:
            entries = campaign.load_manifest(args.manifest)
            print("\n".join(campaign.status_lines(entries, args.results)), flush=True)
            if not args.status:
                campaign.train(entries, args.budget, args.results, args.bundle_out, args.work, args.compile_ahead)
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr, flush=True)
        return 2
    return 0


def finish(code: int) -> None:
    """Exit with ``code``; at once (``os._exit``, output flushed) where a compile-ahead thread is still compiling:
    tearing the interpreter down under XLA's compiling thread aborts the process (``terminate called after
    throwing``, SIGABRT, status 134; an H200 call of 2026-12-24, after its bundles were written), which would
    read as a failed call."""
    if campaign.compiling_ahead():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    finish(main())
