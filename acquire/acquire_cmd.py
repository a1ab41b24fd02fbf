"""``handeye acquire --rig RIG.yaml --out REC.mcap``: guided data collection on a rig."""

from __future__ import annotations

import argparse

from hybrid_handeye.acquire.live import options as live_options


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", required=True, metavar="RIG.yaml", help="the rig file (see examples/sim_rig.yaml)")
    p.add_argument("--out", metavar="REC.mcap", help="the recording to write (must not exist)")
    p.add_argument("--resume", metavar="REC.mcap", help="continue this recording, skipping its completed groups")
    p.add_argument("--groups", type=int, metavar="N", help="board poses (default: plan.groups in the rig file, or 5)")
    p.add_argument("--move", action="store_true",
                   help="let the tool move a real robot (otherwise only motion.allow: true in the rig file does)")
    p.add_argument("--dry-run", action="store_true", help="plan the first group and print the poses; move nothing")
    p.add_argument("--freedrive", action="store_true",
                   help="the operator moves the arm by hand; the tool captures whenever the arm is held still")
    p.add_argument("--target-sigma-mm", type=float, metavar="MM",
                   help="stop (after the move that gets there) once every camera's 1-sigma translation "
                        "uncertainty is at most this")
    p.add_argument("--target-sigma-deg", type=float, metavar="DEG",
                   help="stop once every camera's 1-sigma rotation uncertainty is at most this (with "
                        "--target-sigma-mm: once both are reached)")
    p.add_argument("--quiet", action="store_true", help="print only the summary")
    live_options.add_arguments(p)  # --view PORT, --view-host, --foxglove PORT


def run(args) -> int:
    from hybrid_handeye.acquire.errors import SessionError
    from hybrid_handeye.acquire.session import run_session
    from hybrid_handeye.acquire.settings import load_session_rig

    if not args.out and not args.resume and not args.dry_run:
        raise SessionError("give --out REC.mcap for a new recording, --resume REC.mcap to continue one, or "
                           "--dry-run to only see the plan.")
    if args.out and args.resume:
        raise SessionError("give either --out (a new recording) or --resume (continue one), not both.")
    rig = load_session_rig(args.rig, freedrive=True if args.freedrive else None)  # every problem in one run
    progress = (lambda line: None) if args.quiet else (lambda line: print(line, flush=True))
    with live_options.live_view(args.view, args.foxglove, progress, args.view_host, cameras=list(rig.cameras)) as live:
        summary = run_session(rig, args.out, move=True if args.move else None, dry_run=args.dry_run,
                              resume=args.resume, groups=args.groups, progress=live.progress,
                              target_sigma_mm=args.target_sigma_mm, freedrive=True if args.freedrive else None,
                              observer=live.observer, target_sigma_deg=args.target_sigma_deg)
    if args.dry_run:
        print(f"dry run: {len(summary.planned)} poses planned; nothing was moved or recorded")
        return 0
    views = ", ".join(f"{n} {summary.accepted.get(n, 0)} accepted / {summary.rejected.get(n, 0)} rejected"
                      for n in rig.cameras)
    print(f"recorded {summary.samples} samples in {summary.groups_text()} to {summary.path} ({views})")
    for line in summary.notes():
        print(line)
    for name, T in summary.truth.items():
        t = T[:3, 3] * 1e3
        parent = rig.cameras[name].parent
        print(f"  simulated truth T_{parent}_{name}: t = [{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm")
    return 0
