"""Train one tiny TD3 run and SIGKILL it right after a chosen checkpoint (a test helper).

Usage: ``python train_killed.py <out dir> <config json> <phase> <nth>``: ``phase`` is
``demonstrations``, ``behaviour_cloning`` (the pre-TD3 phase files) or ``td3`` (the step
checkpoints); the process kills itself after the ``nth`` save of that phase, so the kill point
is exact and independent of machine speed.
"""

import json
import os
import signal
import sys

from h2r_pipeline.robot_imitation import checkpoints
from h2r_pipeline.robot_imitation import training as T
from h2r_pipeline.robot_imitation.rl_configs import config_from_dict

SMALL_ENV = {"n_objects": 19, "max_steps": 40}


def main(out: str, config_json: str, phase: str, nth: int) -> None:
    saves = {"n": 0}

    def kill_after(save, matches):
        def wrapped(*args, **kwargs):
            result = save(*args, **kwargs)
            if matches(*args):
                saves["n"] += 1
                if saves["n"] == nth:
                    os.kill(os.getpid(), signal.SIGKILL)
            return result
        return wrapped

    if phase == "td3":
        checkpoints.save_checkpoint = kill_after(checkpoints.save_checkpoint, lambda *a: True)
    else:
        checkpoints.PhaseStore.save = kill_after(checkpoints.PhaseStore.save,
                                                 lambda store, name, state: name == phase)
    config = config_from_dict(json.loads(config_json))
    T.train_policy("reach", "td3", config, out, seed=0, total_steps=120, env_kwargs=SMALL_ENV)
    print("finished without being killed", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]))
