"""The command-line options of the locomotion entry points, defined once.

``python -m navlab.sim.locomotion.train`` / ``report`` and ``nodrift navlab train-locomotion`` /
``locomotion-report`` add them to their parsers. This module imports no JAX, so building the
`nodrift` parser stays fast and keeps JAX out of a server process.
"""

from __future__ import annotations

import argparse

from navlab.sim.cli_style import ArgumentParser

TRAIN_DESCRIPTION = ("PPO-train the Go1 joystick locomotion policy in MJX (a GPU job) and write DIR/go1_policy.npz "
                     "with its training record. Defaults follow MuJoCo Playground's Go1 joystick PPO.")
REPORT_DESCRIPTION = ("Tracking report of a Go1 locomotion policy: per command region, the mean velocity "
                      "tracking error and fall rate, written as tracking.md, tracking.png and tracking.json.")


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=float, default=2e8, help="env steps to train for, in whole chunks")
    p.add_argument("--envs", type=int, default=8192, help="parallel environments")
    p.add_argument("--seed", type=int, default=0, help="random seed of the initial networks and environments")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for go1_policy.npz (created if missing)")
    p.add_argument("--time-limit-s", type=float, default=None, metavar="S",
                   help="stop before this many seconds would be exceeded and save the policy trained so far "
                        "(default: no limit)")
    p.add_argument("--save-every", type=int, default=5, metavar="N", help="chunks between intermediate saves")
    p.add_argument("--iterations-per-chunk", type=int, default=10, metavar="N",
                   help="PPO iterations compiled into one chunk (one progress line each)")
    p.add_argument("--unroll", type=int, default=20, metavar="N", help="rollout length per PPO iteration")
    p.add_argument("--minibatches", type=int, default=32, metavar="N", help="minibatches per PPO epoch")
    p.add_argument("--epochs", type=int, default=4, metavar="N", help="PPO epochs over each rollout")
    p.add_argument("--eval-envs", type=int, default=1024, metavar="N",
                   help="environments of the tracking evaluation recorded with the final policy")
    p.add_argument("--eval-steps", type=int, default=500, metavar="N",
                   help="control steps of that evaluation, 50 a second")


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default=None, metavar="NPZ", help="policy file (default: the shipped Go1 policy)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the report (created if missing)")
    p.add_argument("--envs", type=int, default=1024, help="environments, each holding one sampled command")
    p.add_argument("--steps", type=int, default=500, help="control steps per environment, 50 a second")
    p.add_argument("--seed", type=int, default=0, help="random seed of the sampled commands")


def train_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m navlab.sim.locomotion.train", description=TRAIN_DESCRIPTION)
    add_train_arguments(p)
    return p


def report_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m navlab.sim.locomotion.report", description=REPORT_DESCRIPTION)
    add_report_arguments(p)
    return p
