"""rsl-rl's Gaussian action distribution, sampled without making the host wait for the GPU."""

from __future__ import annotations

import torch
from rsl_rl.modules import GaussianDistribution


class SyncFreeGaussianDistribution(GaussianDistribution):
    """:class:`rsl_rl.modules.GaussianDistribution` whose ``sample()`` never synchronizes.

    ``torch.distributions.Normal.sample()`` calls ``torch.normal(mean, std)``, which on CUDA checks
    ``std >= 0`` on the host: once per rollout step the CPU waited for the GPU (found on an H200 by
    ``torch.cuda.set_sync_debug_mode``). ``mean + std * ε`` draws ε from the same generator with the same
    kernel, so the samples are the ones ``torch.normal`` gives, and rsl-rl's clamp keeps ``std`` positive
    without a check. Everything else (log-probabilities, entropy, KL, the parameters) is rsl-rl's.
    """

    def sample(self) -> torch.Tensor:
        with torch.no_grad():
            mean = self.mean
            return mean + self.std * torch.randn_like(mean)
