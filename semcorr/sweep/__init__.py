"""``semcorr sweep``: Optuna studies over the settings of ``semcorr fit`` and ``semcorr bench``.

A sweep file (``sweeps/*.yaml``, :mod:`semcorr.sweep.definition`) defines one study: the search space in the config
keys fit and bench share (:mod:`semcorr.sweep.keys`), the objective (:mod:`semcorr.sweep.objectives`: task success
on validation pairs, a fit metric, or a function), the sampler, pruner and budget. :mod:`semcorr.sweep.runner`
runs it on any Optuna storage (sqlite by default, PostgreSQL for many workers) and :mod:`semcorr.sweep.report`
writes the table, the best parameters and the pictures. See ``docs/sweeps.md``.
"""

from semcorr.sweep.definition import SweepDefinition, load_sweep

__all__ = ["SweepDefinition", "load_sweep"]
