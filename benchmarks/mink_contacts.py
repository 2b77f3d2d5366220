"""Where an evaluation's arm-arm contacts start: the executor phase, the geom pair, the planned distance.

    python benchmarks/mink_contacts.py RUN --task TASK [--ik mink] [--seeds 150047,150054] [--json]

Replays each seed's closed-loop episode (``kstar.evaluate.run_policy_episode``: the same scene, sampler and
executor) and reports its first arm-arm contact: whether it came while the arms moved (or settled) or while a
gripper opened or closed, the decision's index, the two geoms, the largest joint tracking error at that step,
and the two arms' distance (``BimanualMinkIK.closest_distance``, libccd) at the commanded and at the actual
joints. A negative commanded distance means the plan itself went through the other arm; a positive one that
the execution left the plan. Also the contact steps of the episode by phase.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from kstar.evaluate import run_policy_episode
from kstar.policy import load_policy
from kstar.sim import executor as ex
from kstar.sim.mink_ik import BimanualMinkIK
from kstar.sim.tasks import make_env


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--task", required=True)
    ap.add_argument("--ik", default="mink", choices=ex.IK_SOLVERS)
    ap.add_argument("--seeds", default="150000", help="comma-separated evaluation seeds")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    policy = load_policy(args.run)
    env = make_env(args.task, image_size=policy.config.image_size)
    gauge = BimanualMinkIK(env)
    state: dict = {}
    execute, step = ex.PoseExecutor.execute, ex.PoseExecutor._step

    def on_execute(self, commands, joint_seed=None):
        state["grip"], state["decision"] = self.env.gripper_cmd_open.copy(), state["decision"] + 1
        return execute(self, commands, joint_seed)

    def on_step(self, q, grip, report):
        done = step(self, q, grip, report)
        contacts = self.env.arm_contacts()
        if contacts:
            phase = "gripper" if (np.asarray(grip) != state["grip"]).any() else "motion"
            state["phases"][phase] += 1
            if state["first"] is None:
                actual = self.env.mj_data.qpos.copy()
                commanded = actual.copy()
                for a, idx in enumerate(self.env.arm_qpos):
                    commanded[idx] = np.asarray(q)[self.env.arm_slice(a)]
                state["first"] = {
                    "phase": phase, "decision": state["decision"], "pair": list(contacts[0]),
                    "tracking_error_rad": float(np.abs(np.asarray(q) - self.env.joint_positions()).max()),
                    "commanded_distance_m": gauge.distance_at(commanded),
                    "actual_distance_m": gauge.distance_at(actual),
                }  # fmt: skip
        return done

    ex.PoseExecutor.execute, ex.PoseExecutor._step = on_execute, on_step
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        state.update(decision=0, first=None, phases=Counter())
        ev = run_policy_episode(policy, env, seed, ik=args.ik)
        rows.append({"seed": seed, "success": ev.success, "first_contact": state["first"],
                     "contact_steps": dict(state["phases"])})  # fmt: skip
        if not args.json:
            print(json.dumps(rows[-1]))
    env.close()
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
