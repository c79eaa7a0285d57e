"""The learners, peers over one run driver: each owns its config, losses and a ``make_learner``."""
