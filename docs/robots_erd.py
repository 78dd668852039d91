"""Run example-robot-data's robots from the command line and write docs/robots_erd.md.

Every robot goes through the commands a user types, as subprocesses:

    gproj-qp check-robot erd:NAME --out DIR/NAME.png
    gproj-qp run arm-reach --robot erd:NAME --backend analytical|qp ...   # an arm
    gproj-qp run stand --robot erd:NAME ...                              # a legged robot

and the table is made from what they print and the run folders' metrics.json. Usage
(with example-robot-data installed; about 3 minutes on 2 cores):

    python docs/robots_erd.py [--out /tmp/erd] [--robots ur10 go1 ...]
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ARMS = ["ur10", "panda", "kinova", "z1", "xarm7", "so100", "talos_arm", "baxter"]
LEGGED = ["go1", "a1", "anymal_c", "solo12", "hyq", "go2", "talos", "g1"]


#: what was found about the robots that do not reach their targets (measured on 2026-12-24 by
#: running arm-reach on the robot with one plant property removed in Python)
NOTES = {
    "z1": "The Z1's URDF gives every joint `<dynamics friction=\"1.0\">` (2.0 on joint 2), MuJoCo's "
    "`frictionloss`: no controller cancels it, so the tip settles within friction / stiffness of its target "
    "(`gproj-qp info` says so in its notes). With the friction removed: 0.07 mm.",
    "xarm7": "The xArm7's URDF gives 1 N m of friction and 2-10 N m s/rad of damping on every joint, both "
    "kept by the plant: the tip creeps towards its target (5.6 mm at 3 s, 0.4 mm at 4 s with both removed; "
    "19 mm with either one alone).",
    "talos_arm": "The Talos arm hangs nearly straight down at `half_sitting` (the tip's smallest mobility is "
    "2 % of its largest, along the arm): 5 cm further down is out of its reach, with or without the URDF's "
    "friction and damping (65 mm short with neither).",
    "baxter": "At `neutral` the Baxter's arms are held out; their gravity torque exceeds the URDF's 50 N m "
    "shoulder limits (3.6 times on the analytical backend, which does not limit; the QP backend saturates "
    "at 1.00) and the arms sag: the real robot's gravity-compensation springs are not in the URDF.",
    "go2": "Its feet are COLLADA balls (`foot.dae`): found as point contacts at the foot's origin, about 5 mm "
    "from where the ball touches the floor; the shipped `go2` (a sphere under each foot) holds the CoM "
    "within 0.01 mm on the same scenario.",
}


def gproj(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("gproj-qp") or str(Path(sys.executable).with_name("gproj-qp"))
    return subprocess.run([exe, *args], capture_output=True, text=True)


def check(name: str, out: Path) -> dict:
    t0 = time.perf_counter()
    p = gproj("check-robot", f"erd:{name}", "--out", str(out / f"{name}.png"))
    row: dict = {"check": "ok" if p.returncode == 0 else f"exit {p.returncode}", "check_s": time.perf_counter() - t0}
    if p.returncode != 0:
        row["error"] = (p.stderr.strip().splitlines() or ["?"])[-1]
        return row
    m = re.search(r"nq = (\d+), nv = (\d+), mass ([\d.]+) kg", p.stdout)
    row["nv"], row["mass"] = int(m.group(2)), float(m.group(3))
    m = re.search(r"\|dM\| <= ([\d.e+-]+) kg m\^2", p.stdout)
    row["dM"] = float(m.group(1)) if m else None
    row["dae"] = "no decoder for .dae" in p.stdout
    row["warned"] = "warning" in p.stderr.lower() or "nothing" in p.stdout
    return row


def run(name: str, scenario: str, backend: str | None, out: Path) -> dict:
    folder = out / f"{name}-{scenario}-{backend or 'default'}"
    args = ["run", scenario, "--robot", f"erd:{name}", "--out", str(folder), "--no-figures", "--quiet"]
    if backend:
        args += ["--backend", backend]
    t0 = time.perf_counter()
    p = gproj(*args)
    row: dict = {"exit": p.returncode, "wall_s": time.perf_counter() - t0}
    if p.returncode != 0:
        row["error"] = (p.stderr.strip().splitlines() or ["?"])[-1]
        return row
    folder = Path(re.search(r"written to (.*)/", p.stdout).group(1))
    m = json.loads((folder / "metrics.json").read_text())
    last = m["phases"][-1]["steady_state_error"]
    row.update(
        backend=m["backend"] + (f"/{m['formulation']}" if m.get("formulation") else ""),
        fallback=m["fallback_cycles"],
        torque=m["max_torque_ratio"],
        last=last,
        support=m.get("support"),
        median_us=m["control_time_us"]["median"],
    )
    return row


def fmt_run(r: dict, task: str) -> str:
    if r["exit"] != 0:
        return f"exit {r['exit']}: {r['error']}"
    s = r.get("support")
    if s:
        return (
            f"{'FELL' if s['fell'] else 'stood'}; CoM error {1e3 * r['last']['com']:.2f} mm, base height within "
            f"{1e3 * s['base_height_deviation_m']:.1f} mm, slip <= {1e3 * s['max_slip_m']:.2f} mm"
        )
    return f"tip error {1e3 * r['last'][task]:.3f} mm"


def contact_sheet(images: list[tuple[str, Path]], doc: Path) -> Path:
    """check-robot's images side by side, next to the table (``robots_erd.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 4
    rows = -(-len(images) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.55 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, path) in zip(axes.flat, images):
        ax.imshow(plt.imread(path))
        ax.set_title(f"erd:{name}", fontsize=9)
    fig.tight_layout(pad=0.3)
    out = doc.with_suffix(".png")
    fig.savefig(out, dpi=72)
    plt.close(fig)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/gproj-erd"))
    ap.add_argument("--robots", nargs="*", default=None)
    ap.add_argument("--doc", type=Path, default=HERE / "robots_erd.md")
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    names = args.robots or ARMS + LEGGED
    rows = []
    for name in names:
        c = check(name, args.out)
        runs = []
        if c["check"] == "ok":
            if name in LEGGED:
                runs.append(run(name, "stand", None, args.out))
            else:
                runs += [run(name, "arm-reach", b, args.out) for b in ("analytical", "qp")]
        rows.append((name, c, runs))
        print(name, c.get("check"), [fmt_run(r, "tip") for r in runs], flush=True)
    from importlib.metadata import version

    lines = [
        "<!-- written by docs/robots_erd.py; edit the script, not the table -->",
        "# Robots of example-robot-data from the command line",
        "",
        f"{datetime.date.today()}, example-robot-data {version('example-robot-data')}, gproj-qp "
        f"{version('gproj-qp')}, on a shared 2-core machine. With the package installed "
        "(`pip install 'gproj-qp[erd]'`: example-robot-data and the COLLADA reader for its meshes), "
        "every robot below was run by `python docs/robots_erd.py` through the commands a user types:",
        "",
        "```bash",
        "gproj-qp check-robot erd:NAME                                  # agreement, limits, gains, an image",
        "gproj-qp run arm-reach --robot erd:NAME --backend analytical   # an arm: tasks/arm_reach.toml",
        "gproj-qp run arm-reach --robot erd:NAME --backend qp",
        "gproj-qp run stand --robot erd:NAME                            # a legged robot: tasks/stand.toml (QP)",
        "```",
        "",
        '`arm-reach` puts the tip\'s position task (`frame = "@tip"`: the end of the longest chain of '
        "revolute joints) above the posture and moves its target 5 cm down; the tip error is the mean over "
        'the last second of the 3 s hold. `stand` stands on the contacts found at home (`contacts = "feet"`), '
        "the base started where the feet touch the floor, lowers the CoM 2 cm and raises it again; the CoM "
        "error is over the last second (back at the start), the base height deviation over the whole run "
        '(the 2 cm included). No side file, no tuning: the home posture is the SRDF\'s, the gains `"auto"`.',
        "",
        "| robot | kind | dof | mass [kg] | .dae meshes | check-robot (\\|dM\\|) | run: analytical | run: QP "
        "| fallback cycles | max torque / limit |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c, runs in rows:
        kind = "legged" if name in LEGGED else "arm"
        if c["check"] != "ok":
            lines.append(f"| `erd:{name}` | {kind} | | | | {c['check']}: {c['error']} | | | | |")
            continue
        check_txt = f"ok ({c['dM']:.0e})" if c.get("dM") is not None else "ok"
        dae = "yes" if c["dae"] else "no"
        if kind == "arm":
            a, q = runs
            cells = [fmt_run(a, "tip"), fmt_run(q, "tip")]
            ok = [r for r in runs if r["exit"] == 0]
        else:
            cells = ["(needs a fixed base)", fmt_run(runs[0], "tip")]
            ok = [r for r in runs if r["exit"] == 0]
        fb = ", ".join(str(r["fallback"]) for r in ok)
        tq = ", ".join(f"{r['torque']:.2f}" for r in ok)
        lines.append(
            f"| `erd:{name}` | {kind} | {c['nv']} | {c['mass']:.1f} | {dae} | {check_txt} | {cells[0]} | {cells[1]} "
            f"| {fb} | {tq} |"
        )
    notes = [(n, NOTES[n]) for n, _c, _r in rows if n in NOTES]
    if notes:
        lines += [
            "",
            "What holds the others back (not tuned away: the scenario and the gains are the same for all):",
            "",
        ]
        lines += [f"* `erd:{n}`: {text}" for n, text in notes]
    lines += [
        "",
        "dof: the velocity's size (a floating base's 6 included). The arms' two runs are the two backends on the "
        "same scenario; the legged robots run on the QP backend only (the analytical one, eq. 5 of the paper, "
        "needs a fixed base: `gproj-qp run` chooses the QP backend for them and says so).",
        "",
    ]
    from gproj_qp.erd import erd_names, erd_robots_dir

    loaded, refused = [], []
    for name in erd_names():
        p = gproj("info", f"erd:{name}")
        if p.returncode == 0:
            loaded.append(name)
        else:
            why = " ".join(line.strip() for line in p.stderr.strip().splitlines())
            why = why.removeprefix("gproj-qp: error: ").replace(str(erd_robots_dir()) + "/", "")
            refused.append((name, why.removeprefix("gproj-qp: error: ")))
        print("info", name, "ok" if p.returncode == 0 else refused[-1][1][:100], flush=True)
    lines += [
        f"**Every robot of the installed package, by `gproj-qp info erd:NAME`:** {len(loaded)} of "
        f"{len(loaded) + len(refused)} load: "
        + ", ".join(f"`{n}`" for n in loaded)
        + "."
        + (f" {len(refused)} are refused, each with its reason:" if refused else ""),
        "",
    ]
    lines += [f"* `erd:{n}`: {why}" for n, why in refused] + [""]
    sheet = contact_sheet([(n, args.out / f"{n}.png") for n, c, _r in rows if c["check"] == "ok"], args.doc)
    lines += [f"![The robots at their home postures, as check-robot renders them]({sheet.name})", ""]
    args.doc.write_text("\n".join(lines))
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
