"""Option-GAIL's pieces in-process: the EM step's Viterbi, the discriminator, GAE and one hierarchical PPO update."""

import itertools

import numpy as np
import pytest
import torch
from support.policies import make_any

from lerobot_casil.option_gail.discriminator import OptionDiscriminator
from lerobot_casil.option_gail.options import DemoEpisode, demo_steps, viterbi
from lerobot_casil.option_gail.ppo import OptionCritic, PPOSettings, gae, ppo_update
from lerobot_casil.option_gail.rollouts import RolloutBatch
from lerobot_casil.option_gail.trainer import load_demos, update_discriminator

OBS_KEYS = ["observation.environment_state", "observation.state"]


def test_viterbi_finds_the_most_likely_option_sequence():
    torch.manual_seed(0)
    t_len, k = 5, 3
    log_trans = torch.randn(t_len, k + 1, k).log_softmax(-1)
    log_act = torch.randn(t_len, k) * 2
    best, best_score = None, -float("inf")
    for seq in itertools.product(range(k), repeat=t_len):
        score, prev = 0.0, k
        for t, c in enumerate(seq):
            score += float(log_trans[t, prev, c] + log_act[t, c])
            prev = c
        if score > best_score:
            best, best_score = list(seq), score
    assert viterbi(log_trans, log_act).tolist() == best


def test_gae_stops_at_each_episode_end():
    rewards = torch.ones(4, 2)
    values = torch.zeros(4, 2)
    valid = torch.tensor([[True, True], [True, True], [True, False], [False, False]])
    adv, ret = gae(rewards, values, valid, gamma=0.5, lam=1.0)
    assert torch.allclose(adv[:, 0], torch.tensor([1.75, 1.5, 1.0, 0.0]))  # 3 steps, then nothing
    assert torch.allclose(adv[:, 1], torch.tensor([1.5, 1.0, 0.0, 0.0]))
    assert torch.equal(ret, adv)  # zero values


def test_gae_counts_what_follows_each_end():
    rewards = torch.ones(3, 2)
    values = torch.zeros(3, 2)
    valid = torch.tensor([[True, True], [True, True], [False, True]])
    adv, _ = gae(rewards, values, valid, gamma=0.5, lam=1.0, end_value=torch.tensor([8.0, 4.0]))
    assert torch.allclose(adv[:, 0], torch.tensor([1 + 0.5 + 0.25 * 8, 1 + 0.5 * 8, 0.0]))
    assert torch.allclose(adv[:, 1], torch.tensor([1 + 0.5 + 0.25 + 0.125 * 4, 1 + 0.5 + 0.25 * 4, 1 + 0.5 * 4]))


def test_with_an_absorbing_end_finishing_early_is_worth_more_than_running_out_the_clock():
    """The imitation reward is positive on every step. With nothing after an end, an episode that the env ends
    (task done) after 3 steps returns less than one that runs 10 steps to its time limit: the policy is paid to
    not finish. With the absorbing state after a terminated end, finishing is worth its reward forever."""
    from lerobot_casil.option_gail.ppo import end_values

    t_len, gamma = 10, 0.99
    valid = torch.zeros(t_len, 2, dtype=torch.bool)
    valid[:3, 0], valid[:, 1] = True, True
    critic = OptionCritic(5, 2)
    torch.nn.init.zeros_(critic.net[-1].weight)
    torch.nn.init.zeros_(critic.net[-1].bias)  # V = 0 everywhere: what follows the cut is worth nothing
    batch = RolloutBatch(torch.zeros(t_len, 2, 5), [], ["", ""], torch.zeros(t_len, 2, 1),
                         torch.zeros(t_len, 2, dtype=torch.long), torch.zeros(t_len, 2, dtype=torch.long),
                         torch.zeros(t_len, 2), torch.zeros(t_len, 2), valid, np.array([True, False]),
                         torch.tensor([True, False]), torch.randn(2, 5))  # fmt: skip
    rewards = 0.5 * valid.float()
    zeros = torch.zeros(t_len, 2)
    _, without = gae(rewards, zeros, valid, gamma, 1.0, end_values(critic, batch, None, gamma))
    _, with_end = gae(rewards, zeros, valid, gamma, 1.0, end_values(critic, batch, 0.5, gamma))
    assert without[0, 0] < without[0, 1]  # the bias: running out the clock pays more
    assert with_end[0, 0] > with_end[0, 1]  # finishing pays more
    assert torch.isclose(with_end[0, 0], torch.tensor(0.5 * (1 + gamma + gamma**2) + gamma**3 * 0.5 / (1 - gamma)))
    assert torch.equal(with_end[:, 1], without[:, 1])  # a cut episode is bootstrapped by V, here 0


def test_the_discriminator_learns_that_demos_end_in_the_absorbing_state():
    from lerobot_casil.option_gail.discriminator import absorbing_rows, with_absorbing

    torch.manual_seed(0)
    n, k = 400, 3
    demo = with_absorbing((torch.randn(n, 6), torch.randn(n, 2), torch.randint(k + 1, (n,)), torch.randint(k, (n,))),
                          ends=40)  # fmt: skip
    policy = with_absorbing((torch.randn(n, 6), torch.randn(n, 2), torch.randint(k + 1, (n,)), torch.randint(k, (n,))),
                            ends=0)  # episodes that never finished  # fmt: skip
    disc = OptionDiscriminator(6, 2, k, absorbing=True)
    update_discriminator(disc, torch.optim.Adam(disc.parameters(), lr=1e-3), policy, demo, epochs=30, batch_size=64)
    with torch.no_grad():
        step_reward = float(disc.reward(*policy).mean())
    assert disc.absorbing_reward() > 2 * step_reward
    # an absorbing row is the flag alone: whatever else it carries is ignored
    row = absorbing_rows(1, 6, 2)
    noisy = (torch.randn(1, 6), torch.randn(1, 2), torch.tensor([1]), torch.tensor([2]), row[4])
    assert torch.allclose(disc(*noisy), disc(*row))


def test_resuming_a_run_with_the_other_absorbing_setting_is_refused(tmp_path):
    from lerobot_casil.option_gail.trainer import TRAINING_STATE, OptionGAILConfig, OptionGAILError, _Run

    last = tmp_path / "run" / "checkpoints" / "last"
    last.mkdir(parents=True)
    torch.save({"config": {}}, last / TRAINING_STATE)  # a run from before the option: no absorbing end
    with pytest.raises(OptionGAILError, match="absorbing_end=False; resume it with --no-absorbing-end"):
        _Run(OptionGAILConfig(policy_path=tmp_path, output_dir=tmp_path / "run", resume=True))


@pytest.fixture(scope="module")
def hbc_and_demos(fetch_dataset):
    from lerobot.policies.factory import make_pre_post_processors

    policy, meta = make_any("hbc", fetch_dataset, text_encoder="hashing", dropout=0.0)
    policy.eval()
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    demos = load_demos("local/casil_fetch", fetch_dataset, pre, OBS_KEYS)
    return policy, demos


def test_demos_are_normalised_and_get_one_option_per_step(hbc_and_demos):
    policy, demos = hbc_and_demos
    assert len(demos) == 12 and all(isinstance(d, DemoEpisode) for d in demos)
    obs, action, prev, option = demo_steps(policy, demos, OBS_KEYS)
    n = sum(d.action.shape[0] for d in demos)
    assert obs.shape == (n, 28) and action.shape == (n, 4)
    assert abs(float(action.mean())) < 0.2 and 0.7 < float(action.std()) < 1.3  # the preprocessor's MEAN_STD
    k = policy.config.num_options
    assert int((prev == k).sum()) == 12  # each episode starts from the start option
    assert option.max() < k and prev.max() <= k


def test_the_action_std_is_refit_to_its_maximum_likelihood_on_the_demos(hbc_and_demos):
    import copy

    from lerobot_casil.option_gail.hierarchy import step_tokens
    from lerobot_casil.option_gail.options import fit_action_std

    policy, demos = hbc_and_demos
    policy = copy.deepcopy(policy)
    with torch.no_grad():
        tokens = [step_tokens(policy, ep.obs, [ep.task] * ep.action.shape[0]) for ep in demos]
        paths = [viterbi(policy._transition_logp(t), policy._action_logp(t, ep.action)[0])
                 for t, ep in zip(tokens, demos, strict=True)]  # fmt: skip

        def log_likelihood():  # of the demo actions under the options fit_action_std infers
            return sum(float(policy._action_logp(t, ep.action)[0][torch.arange(p.numel()), p].sum())
                       for t, ep, p in zip(tokens, demos, paths, strict=True))  # fmt: skip

        before_std, before = policy.log_std.exp().clone(), log_likelihood()
        std = fit_action_std(policy, demos)
        best = log_likelihood()
        assert best > before and torch.allclose(policy.log_std.exp(), std)
        assert not torch.allclose(std, before_std)
        for factor in (0.8, 1.25):  # the maximum: a narrower or a wider std fits the demos worse
            policy.log_std.copy_(std.log() + np.log(factor))
            assert log_likelihood() < best


def test_discriminator_separates_demo_steps_from_random_ones(hbc_and_demos):
    policy, demos = hbc_and_demos
    torch.manual_seed(0)
    demo = demo_steps(policy, demos, OBS_KEYS)
    n, k = demo[0].shape[0], policy.config.num_options
    random_steps = (demo[0][torch.randperm(n)], torch.randn(n, 4) * 1.5, torch.randint(k + 1, (n,)),
                    torch.randint(k, (n,)))  # fmt: skip
    disc = OptionDiscriminator(28, 4, k)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    update_discriminator(disc, opt, random_steps, demo, epochs=40, batch_size=128)
    with torch.no_grad():
        held_out = (demo[0], torch.randn(n, 4) * 1.5, torch.randint(k + 1, (n,)), torch.randint(k, (n,)))
        random_right = float((disc(*held_out) > 0).float().mean())  # fresh random steps: called "policy"
        demo_right = float((disc(*demo) < 0).float().mean())
        assert (random_right + demo_right) / 2 > 0.85
        assert float(disc.reward(*demo).mean()) > 3 * float(disc.reward(*held_out).mean())


def _sampled_batch(policy, obs_rows: torch.Tensor, t_len: int, n: int, seed: int) -> RolloutBatch:
    """Options and actions sampled from the policy at fixed states, laid out as a rollout (T, N)."""
    from lerobot_casil.option_gail.hierarchy import action_distribution, option_distribution, step_tokens

    torch.manual_seed(seed)
    k = policy.config.num_options
    policy_obs, cols = [], {key: [] for key in ("prev", "option", "action", "lp_o", "lp_a")}
    prev = torch.full((n,), k, dtype=torch.long)
    with torch.no_grad():
        for t in range(t_len):
            rows = obs_rows[t * n : (t + 1) * n]
            obs = {"observation.environment_state": rows[:, :18], "observation.state": rows[:, 18:]}
            tokens = step_tokens(policy, obs, [policy.config.tasks[0]] * n)
            options = option_distribution(policy, tokens, prev)
            option = options.sample()
            actions = action_distribution(policy, tokens, option)
            action = actions.sample()
            for key, value in (("prev", prev), ("option", option), ("action", action),
                               ("lp_o", options.log_prob(option)), ("lp_a", actions.log_prob(action).sum(-1))):
                cols[key].append(value)
            policy_obs.append(obs)
            prev = option
    flat = torch.stack([torch.cat([o["observation.environment_state"], o["observation.state"]], -1) for o in policy_obs])
    s = {key: torch.stack(v) for key, v in cols.items()}
    return RolloutBatch(flat, policy_obs, [policy.config.tasks[0]] * n, s["action"], s["prev"], s["option"],
                        s["lp_o"], s["lp_a"], torch.ones(t_len, n, dtype=torch.bool), np.zeros(n, dtype=bool))


def test_one_ppo_update_raises_the_discriminator_reward_of_sampled_actions(hbc_and_demos):
    import copy

    policy, demos = hbc_and_demos
    policy = copy.deepcopy(policy)  # the fixture's policy stays as trained for the other tests
    torch.manual_seed(1)
    demo = demo_steps(policy, demos, OBS_KEYS)
    t_len, n = 16, 16
    states = demo[0][torch.randperm(demo[0].shape[0])[: t_len * n]]
    before = _sampled_batch(policy, states, t_len, n, seed=2)
    disc = OptionDiscriminator(28, 4, policy.config.num_options)
    update_discriminator(disc, torch.optim.Adam(disc.parameters(), lr=1e-3),
                         tuple(x.reshape(t_len * n, *x.shape[2:]) for x in (before.obs, before.action,
                                                                           before.prev_option, before.option)),
                         demo, epochs=10, batch_size=128)  # fmt: skip

    def mean_reward(batch):
        with torch.no_grad():
            return float(disc.reward(batch.obs.reshape(t_len * n, -1), batch.action.reshape(t_len * n, -1),
                                     batch.prev_option.reshape(-1), batch.option.reshape(-1)).mean())  # fmt: skip

    critic = OptionCritic(28, policy.config.num_options)
    optimizer = torch.optim.Adam([{"params": policy.parameters(), "lr": 1e-3}, {"params": critic.parameters()}])
    rewards = disc.reward(before.obs.reshape(t_len * n, -1), before.action.reshape(t_len * n, -1),
                          before.prev_option.reshape(-1), before.option.reshape(-1)).detach().reshape(t_len, n)
    # gamma 0: each step's advantage is its own reward (less the critic's guess), the effect under test
    ppo_update(policy, critic, before, rewards, PPOSettings(epochs=4, gamma=0.0), optimizer)
    after = _sampled_batch(policy, states, t_len, n, seed=2)
    assert mean_reward(after) > mean_reward(before) * 1.2


def test_the_kl_target_stops_an_update_before_it_moves_the_policy_far(hbc_and_demos):
    import copy

    from lerobot_casil.option_gail.hierarchy import action_distribution, option_distribution, step_tokens

    policy0, demos = hbc_and_demos
    demo = demo_steps(policy0, demos, OBS_KEYS)
    t_len, n = 8, 16
    states = demo[0][torch.randperm(demo[0].shape[0], generator=torch.Generator().manual_seed(3))[: t_len * n]]
    batch = _sampled_batch(policy0, states, t_len, n, seed=4)
    rewards = torch.randn(t_len, n, generator=torch.Generator().manual_seed(5))

    def kl_after(target_kl):
        policy = copy.deepcopy(policy0)
        torch.manual_seed(6)
        critic = OptionCritic(28, policy.config.num_options)
        optimizer = torch.optim.Adam([{"params": policy.parameters(), "lr": 3e-3}, {"params": critic.parameters()}])
        stats = ppo_update(policy, critic, batch, rewards, PPOSettings(epochs=8, minibatch_size=16,
                                                                       target_kl=target_kl), optimizer)  # fmt: skip
        with torch.no_grad():
            obs = {key: torch.cat([o[key] for o in batch.policy_obs]) for key in batch.policy_obs[0]}
            tokens = step_tokens(policy, obs, batch.tasks * t_len)
            log_ratio = (option_distribution(policy, tokens, batch.prev_option.reshape(-1)).log_prob(batch.option.reshape(-1))
                         + action_distribution(policy, tokens, batch.option.reshape(-1)).log_prob(
                             batch.action.reshape(t_len * n, -1)).sum(-1)
                         - batch.logp_option.reshape(-1) - batch.logp_action.reshape(-1))  # fmt: skip
        return float((log_ratio.exp() - 1 - log_ratio).mean()), stats

    free, free_stats = kl_after(0.0)
    held, held_stats = kl_after(0.01)
    assert not free_stats["stopped_by_kl"] and free_stats["policy_steps"] == free_stats["ppo_steps"] == 8 * 8
    assert held_stats["stopped_by_kl"] and held_stats["policy_steps"] < held_stats["ppo_steps"] == 8 * 8
    assert held < 0.5 * free


def test_a_checkpoint_that_is_not_hbc_is_refused_with_the_fix(fetch_dataset, tmp_path):
    from lerobot_casil.option_gail.trainer import OptionGAILConfig, OptionGAILError, load_hbc

    bc, _ = make_any("bc", fetch_dataset, text_encoder="hashing")
    bc.save_pretrained(tmp_path / "bc")
    with pytest.raises(OptionGAILError, match="holds a 'bc' checkpoint.*lerobot-train --config_path=configs/policy/hbc"):
        load_hbc(tmp_path / "bc")
    with pytest.raises(OptionGAILError, match="no config.json"):
        load_hbc(tmp_path)
    with pytest.raises(OptionGAILError, match="num_envs"):
        OptionGAILConfig(policy_path=tmp_path, output_dir=tmp_path, num_envs=0)


def test_resume_without_a_run_and_a_second_run_into_one_folder_are_refused(tmp_path):
    from lerobot_casil.option_gail.trainer import OptionGAILConfig, OptionGAILError, _Run

    with pytest.raises(OptionGAILError, match="no checkpoint to resume"):
        _Run(OptionGAILConfig(policy_path=tmp_path, output_dir=tmp_path / "run", resume=True))
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    with pytest.raises(OptionGAILError, match="already holds an Option-GAIL run; pass --resume"):
        _Run(OptionGAILConfig(policy_path=tmp_path, output_dir=tmp_path / "run"))


def test_batches_of_different_lengths_go_side_by_side(hbc_and_demos):
    from lerobot_casil.option_gail.rollouts import concat_batches

    policy, demos = hbc_and_demos
    states = demo_steps(policy, demos, OBS_KEYS)[0]
    a, b = _sampled_batch(policy, states[:12], 3, 4, seed=0), _sampled_batch(policy, states[:10], 5, 2, seed=1)
    both = concat_batches([a, b])
    assert both.valid.shape == (5, 6) and both.obs.shape == (5, 6, 28) and len(both.tasks) == 6
    assert both.valid[:3, :4].all() and not both.valid[3:, :4].any() and both.valid[:, 4:].all()
    assert torch.equal(both.action[:, 4:], b.action) and torch.equal(both.option[:3, :4], a.option)
    assert both.policy_obs[4]["observation.state"].shape == (6, 10) and both.env_steps == a.env_steps + b.env_steps


def test_each_batch_of_episodes_is_new(hbc_and_demos, fetch_dataset):
    """Two batches in the same vector env start from their own seeds (LeRobot's envs freeze after an episode
    ends and thaw only for a new rollout), and a batch runs until every episode has ended."""
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.configs import CasILFetchEnv
    from lerobot_casil.option_gail.rollouts import sample_episodes

    policy, _ = hbc_and_demos
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=fetch_dataset)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    cfg = CasILFetchEnv(episode_length=12)
    env = next(iter(next(iter(make_env(cfg, n_envs=2).values())).values()))
    env_pre, env_post = make_env_pre_post_processors(cfg, policy.config)
    try:
        first = sample_episodes(env, policy, (env_pre, env_post, pre, post), OBS_KEYS, [0, 1])
        second = sample_episodes(env, policy, (env_pre, env_post, pre, post), OBS_KEYS, [2, 3])
    finally:
        env.close()
    assert first.valid.shape == (12, 2) and first.env_steps == 24 == second.env_steps
    assert not torch.allclose(first.obs[0], second.obs[0])  # new seeds, new start states
    assert not torch.allclose(second.obs[0], second.obs[-1])  # the second batch moves: not a frozen replay
    # 12 steps of an untrained policy never finish fetch: both episodes are cut by the time limit, and what
    # would follow each is the observation after its 12th step, not one the policy acted on
    assert not first.terminated.any() and first.final_obs.shape == (2, 28)
    assert not torch.allclose(first.final_obs, first.obs[-1])
