"""HiPPO's own rollout against the core HierarchySampler executing HiPPO's latents as skills.

Why the HiPPO adapter keeps its own low-level loop (docs/writing_an_adapter.md): Coin-gatherer at
the example's settings (50 copies, latent_dim 18, period drawn from U{2..23}, horizon 50),
the adapter's rollout of 62,500 low-level steps against the same manager and skill network run
through ``HierarchySampler.collect``: each latent ``z`` is a Skill whose ``act`` is the numpy
skill network at ``z`` with ``tau`` from its copy's period and whose stop is the period's end.
The shared route records nothing per low-level step (PPO needs obs, tau, z, action, log-prob and
reward per tick; ``collect`` gives none of them), so its figure is an upper bound of its speed.
Low-level steps per second, rounds interleaved, medians and their ratio.

    python benchmarks/bench_hippo_shared_sampler.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from asa_plugin.adapters.hippo import HippoAdapter
from asa_plugin.adapters.hippo.distributions import categorical_sample
from asa_plugin.adapters.hippo.sampling import _NumpySampler
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.sampling.sampler import HierarchySampler

PERIOD_MIN, PERIOD_MAX, LATENTS, NUM_ENVS = 2, 23, 18, 50


class PeriodStop:
    """Stops a latent's execution at the end of the period drawn when it began."""

    def __init__(self, skill: LatentSkill):
        self.skill = skill

    def reset(self, num_slots, rng):
        pass

    def begin(self, slots, start_observations):
        pass

    def should_stop(self, observations, steps, slots):
        return steps >= self.skill.period[slots]


class LatentSkill:
    """HiPPO's skill network at one latent, as a core Skill."""

    def __init__(self, z, adapter, sampler, rng, noise_rng):
        self.z, self.adapter, self.sampler = z, adapter, sampler
        self.rng, self.noise_rng = rng, noise_rng
        self.stop_function = PeriodStop(self)
        self.name = f"z{z}"
        self.period = np.ones(0, dtype=np.int64)

    def reset(self, num_slots, rng):
        self.period = np.ones(num_slots, dtype=np.int64)

    def begin(self, slots, start_observations):
        self.period[slots] = self.rng.integers(PERIOD_MIN, PERIOD_MAX + 1, size=len(slots))

    def act(self, observations, steps, slots):
        a = self.adapter
        tau = ((self.period[slots] - steps) / float(PERIOD_MAX)).astype(np.float32)
        noise = a.action_dist.noise(self.noise_rng, len(slots))
        raw, _ = self.sampler.act(a.scaler(observations), tau, np.full(len(slots), self.z), noise)
        return a.action_dist.to_env(raw)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    suite = CoinGathererSuite(skill_cap=150)
    adapter = HippoAdapter(suite=suite, seed=0, steps_per_iteration=5000, latent_dim=LATENTS,
                           period_min=PERIOD_MIN, period_max=PERIOD_MAX, horizon=50,
                           num_envs=NUM_ENVS, gamma=0.99)
    numpy_sampler = _NumpySampler(adapter)
    rng, noise_rng, decide_rng = (np.random.default_rng(s) for s in (1, 2, 3))
    skills = [LatentSkill(z, adapter, numpy_sampler, rng, noise_rng) for z in range(LATENTS)]
    shared = HierarchySampler(suite.make_vector_env(NUM_ENVS, 0), skills, horizon=50,
                              skill_cap=PERIOD_MAX, seed=0, gamma=0.99, compiled=False)

    def decide(observations, copies):
        probabilities = numpy_sampler.manager(adapter.scaler(observations))
        z, _ = categorical_sample(probabilities, decide_rng.random(len(copies)))
        return z, {}

    print(f"# load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    own_rates, shared_rates = [], []
    for r in range(args.rounds):
        t = time.perf_counter()
        adapter.sampling.run(numpy_sampler, adapter.rollout_length)
        own = time.perf_counter() - t
        own_rates.append(adapter.rollout_length * adapter.num_envs / own)
        t = time.perf_counter()
        rollout = shared.collect(100, decide)
        seconds = time.perf_counter() - t
        shared_rates.append(int(rollout.low_level_steps.sum()) / seconds)
        shared.pop_trajectories()
        shared.pop_episode_stats()
        print(f"round {r}: own rollout {own_rates[-1]:,.0f} low-level steps/s, shared sampler "
              f"{shared_rates[-1]:,.0f}/s")
    own_median, shared_median = np.median(own_rates), np.median(shared_rates)
    print(f"median: own rollout {own_median:,.0f} low-level steps/s, shared sampler "
          f"{shared_median:,.0f}/s; own / shared {own_median / shared_median:.1f}x")


if __name__ == "__main__":
    main()
