"""The learners, peers over one run driver: each owns its config, network config, losses and ``make_learner``.

A new learner is one module with a ``SPEC`` (``base.LearnerSpec``) plus one line here.
"""

from swarm_mjx.learners import maac, ppo
from swarm_mjx.learners.base import Learner, LearnerSpec

LEARNERS: dict[str, LearnerSpec] = {"ppo": ppo.SPEC, "maac": maac.SPEC}

__all__ = ["LEARNERS", "Learner", "LearnerSpec"]
