"""Contact switches of a floating-base robot: the blend of the switch's ends (the default),
one QP at the interpolated activation, and the abrupt switch the peers do.

Runs a scenario with contact releases and engagements (default ``g1-foot-switch``: the G1
releases its right foot, lifts it, puts it down and engages it again) three times in
MuJoCo, and draws, around each switch, the largest torque change per 1 ms cycle (closed
loop: the controller's answer to the plant included) and the commanded normal load of the
switching contact; the table gives, per switch, the closed-loop step, the switch's own
step (against a twin controller one cycle behind on the contacts, on the same state) and
its load rate.

Usage: python examples/contact_switching.py [--scenario g1-foot-switch] [--out runs/contact-switching]
       [--short]  (the release only)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import gproj_qp as g
from gproj_qp.experiment import run_scenario
from gproj_qp.runlog import load_log

VARIANTS = (  # drawn in this order: the blend on top
    ("interpolated s (one QP, 0.5 s)", {}, {"contact_switching": "interpolate"}),
    ("abrupt (one cycle: the peers)", {"contact_transition": 0.0}, {}),
    ("blend (eq. 7, 0.5 s; default)", {}, {}),
)
COLOURS = ("tab:orange", "tab:red", "tab:blue")
WIDTHS = (0.9, 1.6, 1.3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Blended, interpolated and abrupt contact switches, side by side.")
    p.add_argument("--scenario", default="g1-foot-switch")
    p.add_argument("--out", default="runs/contact-switching")
    p.add_argument("--short", action="store_true", help="simulate up to the end of the first switch only")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for k, (label, overrides, options) in enumerate(VARIANTS):
        sc = g.load_scenario(args.scenario, **overrides)
        switches = [(c.name, sw) for c in sc.stack.contacts for sw in sc.stack.contact_schedule(c.name).switches]
        if not switches:
            raise g.InputError(f"scenario {args.scenario!r} switches no contact")
        switches.sort(key=lambda x: x[1].t1)
        duration = switches[0][1].t2 + 0.3 if args.short else sc.duration
        res = run_scenario(sc, "qp", out / f"run{k}", duration=duration, figures=False, controller_options=options)
        runs.append((label, sc, load_log(res.folder), res.metrics["support"]))
    sc0, switches0 = (
        runs[0][1],
        [
            (c.name, sw)
            for c in runs[0][1].stack.contacts
            for sw in runs[0][1].stack.contact_schedule(c.name).switches
            if sw.t1 < runs[0][2]["t"][-1]
        ],
    )
    switches0.sort(key=lambda x: x[1].t1)
    names = [c.name for c in sc0.stack.contacts]
    fig, axes = plt.subplots(2, len(switches0), figsize=(6.5 * len(switches0), 7.0), squeeze=False, sharey="row")
    for j, (cname, sw) in enumerate(switches0):
        kind = "engagement" if sw.target == 1.0 else "release"
        lo, hi = sw.t1 - 0.2, max(sw.t2, sw.t1 + 0.5) + 0.5
        kc = names.index(cname)
        for (label, _sc, log, _m), colour, lw in zip(runs, COLOURS, WIDTHS):
            t = np.asarray(log["t"])
            m = (t >= lo) & (t <= hi)
            step = np.full(len(t), np.nan)
            step[1:] = np.max(np.abs(np.diff(log["tau_cmd"], axis=0)), axis=1)
            axes[0, j].semilogy(t[m], np.maximum(step[m], 1e-5), color=colour, lw=lw, label=label)
            load = np.asarray(log["contact_force"]).reshape(len(t), len(names), 3)[:, kc, 2]
            axes[1, j].plot(t[m], load[m], color=colour, lw=lw, label=label)
        for ax in axes[:, j]:
            ax.axvspan(sw.t1, max(sw.t2, sw.t1 + 1e-3), color="0.85", zorder=0)
            ax.grid(True, which="both", alpha=0.3)
        axes[0, j].set_title(f"{cname} {kind} at {sw.t1:g} s (grey: the blended/interpolated switch)")
        axes[1, j].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("largest torque change per 1 ms cycle [N m]\n(closed loop, log)")
    axes[1, 0].set_ylabel("commanded normal load of the contact [N]")
    axes[0, 0].set_ylim(3e-4, 3e1)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[0, 0].legend(handles[::-1], labels[::-1], loc="upper right", fontsize=8)
    fig.suptitle(f"{args.scenario}: contact switches, blended vs interpolated vs abrupt (MuJoCo, 1 kHz)")
    fig.tight_layout()
    png = out / "contact_switching.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    lines = [
        f"# {args.scenario}: contact switches",
        "",
        "| switch | variant | closed-loop step [N m] | own step [N m] | own load rate [N/s] | fell |",
        "|---|---|---|---|---|---|",
    ]
    for label, _sc, _log, sup in runs:
        for sw in sup["switches"]:
            own = sw.get("switch_torque_step")
            rate = sw.get("switch_load_rate")
            lines.append(
                f"| {sw['contact']} {sw['kind']} at {sw['t_start']:g} s | {label} | {sw['max_torque_step']:.3f} | "
                + ("n/a" if own is None else f"{own:.3f}")
                + " | "
                + ("n/a" if rate is None else f"{rate:.3g}")
                + f" | {'yes' if sup['fell'] else 'no'} |"
            )
    (out / "contact_switching.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {png} and {out / 'contact_switching.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
