"""The kitchen expert's kettle push ends on what the simulator shows, not on a step budget no observation holds."""

import numpy as np
import pytest

from lerobot_casil.bench.envs.kitchen import KitchenEnv
from lerobot_casil.bench.experts.kitchen import KETTLE_Y, KitchenExpert


@pytest.mark.parametrize("seed", [1, 2])  # both ran the old push out to its budget
def test_kettle_push_ends_when_the_kettle_rests_on_the_burner_not_at_its_step_budget(seed):
    """In most episodes the kettle stops against the burner short of the push's far target; the push must end
    then (the env already counts the kettle done), not push a kettle that no longer moves until its budget runs
    out: those still frames end on a count the demos' observations do not show."""
    env = KitchenEnv()
    env.reset(seed=seed)
    expert = KitchenExpert(seed=seed)
    expert.act(env.raw_obs)  # binds the simulator and makes the plan
    # the kettle push: the kettle subtask's segment with the largest step budget
    push = max((i for i, (phase, _) in enumerate(expert._plan) if phase == 1),
               key=lambda i: expert._plan[i][1].max_steps)
    steps_in_push, kettle_y = 0, []
    for _ in range(400):
        action, _ = expert.act(env.raw_obs)
        if expert._index > push:
            break
        if expert._index == push:
            steps_in_push += 1
            kettle_y.append(float(env.data.qpos[KETTLE_Y]))
        env.step(action)
    env.close()
    assert expert._index > push, "the expert never left the kettle push"
    assert "kettle" in env.completed
    assert steps_in_push < expert._plan[push][1].max_steps
    assert kettle_y[-1] - kettle_y[0] > 0.05  # it did push the kettle back before it stopped
    assert np.all(np.diff(kettle_y[-4:]) < 0.003)  # and ended only once it had come to rest
