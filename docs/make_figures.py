"""The figures of README.md and docs/controller.md (run: python docs/make_figures.py).

* docs/laws_side_by_side.png (docs/controller.md, "Two tracking laws"): the library's sample-and-hold loop
  (controller_fmu.closed_loop.simulate, the same code the FMUs run) on the default 4-link step at h = 1 ms
  from the default perturbation: the paper's Theorem 3 law and the sampled-data LQR side by side, with the
  nominal plant and with a plant 5 % heavier than the controller's model (where the paper's law diverges).
* docs/default_step.png and docs/default_errors.png (README.md): the pictures ``ga-walker run`` draws for the
  default co-simulation (fig4_stick_figures.png, fig3_errors.png), run through the command line in a child
  process (the FMUs must not share this interpreter, which has imported the project's packages).
* docs/walk_stick_figures.png and docs/walk_errors.png (README.md): the same of ``ga-walker walk`` (README's
  command: the shipped 4-link gait, 10 heel strikes).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controller_fmu.closed_loop import simulate  # noqa: E402
from controller_fmu.sampled import SampledLQR  # noqa: E402
from controller_fmu.scenarios import scenario  # noqa: E402
from plant_fmu.mechanics import LinkChain  # noqa: E402

OUT = Path(__file__).with_name("laws_side_by_side.png")


def heavier(chain: LinkChain, s: float) -> LinkChain:
    p = chain.parameters()
    return LinkChain(np.array(p["m"]) * s, p["l"], p["lc"], np.array(p["J"]) * s, p["g"])


def main() -> Path:
    sc = scenario(4)
    ctrl = sc.controller()
    laws = {"paper's Theorem 3 (theta = 20)": ctrl, "sampled-data LQR (default)": SampledLQR(ctrl, 1e-3)}
    q0, qd0 = sc.initial_state(ctrl)
    cases = {"plant = model": ctrl.chain, "plant 5 % heavier": heavier(ctrl.chain, 1.05)}
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, constrained_layout=True)
    colors = {"paper's Theorem 3 (theta = 20)": "tab:red", "sampled-data LQR (default)": "tab:blue"}
    for col, (cname, plant) in enumerate(cases.items()):
        for lname, law in laws.items():
            r = simulate(law, plant, q0, qd0, 0.5, 1e-3)
            err = np.abs(r.q - r.q_ref).max(axis=1)
            tau = np.abs(r.tau).max(axis=1)
            label = lname if r.success else f"{lname}: diverged at t = {r.t[-1]:.3f} s"
            axes[0, col].semilogy(r.t, np.maximum(err, 1e-7), color=colors[lname], label=label)
            axes[1, col].semilogy(r.t, np.maximum(tau, 1e-3), color=colors[lname], label=lname)
            if not r.success:
                for ax in axes[:, col]:
                    ax.axvline(r.t[-1], color=colors[lname], ls=":", lw=1)
        axes[0, col].set_title(f"default 4-link step, h = 1 ms, {cname}")
        axes[0, col].set_ylabel("max_i |q_i - q_ref,i| [rad]")
        axes[1, col].set_ylabel("max_j |tau_j| [N m]")
        axes[1, col].set_xlabel("t [s]")
        axes[0, col].axhline(5e-3, color="gray", ls="--", lw=0.8)
        axes[1, col].axhline(100.0, color="gray", ls="--", lw=0.8)
        axes[0, col].set_ylim(1e-6, 10)
        axes[1, col].set_ylim(1e-1, 1e5)
        axes[0, col].legend(fontsize=8, loc="upper left")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("The two outer laws on the same step (dashed: issue 10's 5 mrad and 100 N m)", fontsize=11)
    fig.savefig(OUT, dpi=110)
    return OUT


def default_run_figures() -> list:
    """``ga-walker run`` (the default co-simulation) in a child process; its Fig. 4 and Fig. 3 copied here."""
    here = Path(__file__).resolve().parent
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "orchestrator", "run", "--out", tmp, "--no-gif", "-q"], check=True)
        pairs = (("fig4_stick_figures.png", "default_step.png"), ("fig3_errors.png", "default_errors.png"))
        for src, dst in pairs:
            shutil.copyfile(Path(tmp) / src, here / dst)
    return [here / dst for _, dst in pairs]


def walk_figures() -> list:
    """``ga-walker walk`` (README's command) in a child process; its Fig. 4 and Fig. 3 copied here."""
    here = Path(__file__).resolve().parent
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "orchestrator", "walk", "--out", tmp, "--no-gif", "-q"], check=True)
        pairs = (("fig4_stick_figures.png", "walk_stick_figures.png"), ("fig3_errors.png", "walk_errors.png"))
        for src, dst in pairs:
            shutil.copyfile(Path(tmp) / src, here / dst)
    return [here / dst for _, dst in pairs]


if __name__ == "__main__":
    print(main())
    for p in default_run_figures() + walk_figures():
        print(p)
