"""How far the paper's one Euler step lands from where the robot drives, and how close the env's arc
step with the hold's mean speed comes to a recording:

    python -m experiments.robot.integrator          # prints both tables (docs/robot.md quotes them)

1. Random holds (speed 0.3-1 m/s, a random earlier speed and command) on the `default` robot:
   the robot's continuous motion against one Euler step of the paper's update with the robot's own
   end speed (the end point moved along the end heading), the position gap's median and 90th
   percentile per hold length and steering range.
2. The robot simulator's recordings (20,000 rows of joystick-style driving): each row's next
   position against the env's arc step from its start with the hold's measured mean speed (the
   next row's speed column), and against the nominal model (the commanded speed).
"""

import argparse

import numpy as np

from envs.dynamics_pipeline import robot_sim
from envs.limo.kinematics import WHEELBASE_M, arc_end


def euler_gap(duration: float, max_steering: float, robot=robot_sim.DEFAULT_ROBOT, n: int = 2000, seed: int = 0):
    rng = np.random.default_rng(seed)
    start = dict(x=np.zeros(n), y=np.zeros(n), theta=np.zeros(n), v=rng.uniform(0, 1, n), prev_cmd=rng.uniform(0, 1, n))
    v, steering = rng.uniform(0.3, 1.0, n), rng.uniform(-max_steering, max_steering, n)
    moved = robot_sim.robot_step(dict(start), duration, v, steering, robot)
    heading = moved["v"] / WHEELBASE_M * np.tan(steering) * duration  # the paper's end heading, from 0
    euler = (moved["v"] * duration * np.cos(heading), moved["v"] * duration * np.sin(heading))
    gap = np.hypot(euler[0] - moved["x"], euler[1] - moved["y"])
    return float(np.median(gap)), float(np.percentile(gap, 90))


def recording_residuals(robot_name: str, rows: int = 20_000, seed: int = 0):
    data = robot_sim.generate(rows, seed, robot_sim.load_robot(robot_name))
    x, same = data.inputs, data.segment[1:] == data.segment[:-1]
    row, mean_speed, target = x[:-1][same], x[1:, 2][same], data.next_pos[:-1][same]

    def rms(speed):
        length = speed * row[:, 4]
        end = arc_end(row[:, 0], row[:, 1], row[:, 3], length, length * np.tan(row[:, 6]) / WHEELBASE_M, xp=np)
        return float(np.sqrt(np.mean((end[0] - target[:, 0]) ** 2 + (end[1] - target[:, 1]) ** 2)))

    return rms(mean_speed), rms(row[:, 5])


def main(argv=None) -> int:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    print("| hold (s) | one Euler step vs the robot, median / 90th percentile (mm): |steering| < 0.3 | < 1 |")
    print("|---|---|---|")
    for duration in (0.05, 0.1, 0.25, 0.5):
        cells = [euler_gap(duration, s) for s in (0.3, 1.0)]
        print(f"| {duration} | " + " | ".join(f"{m * 1e3:.1f} / {p * 1e3:.1f}" for m, p in cells) + " |")
    print()
    print("| robot | arc step with the hold's mean speed, RMS (mm) | nominal model, RMS (mm) |")
    print("|---|---|---|")
    for name in ("default", "shifted"):
        arc, nominal = recording_residuals(name)
        print(f"| {name} | {arc * 1e3:.2f} | {nominal * 1e3:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
