"""The table of baseline planners: name -> factory.

A factory is ``factory(terrain, **options) -> planner`` (a
:class:`~adp_ti.planning.PlannerProtocol`); it takes the options it knows from the
experiments' common set (``seed``, ``time_limit_s``, ``fmt_samples``,
``rrt_iterations``, ``lethal_hazards``) and ignores the others.  The planner modules
register themselves (``A*`` in :mod:`adp_ti.baselines.astar`, ``FMT*`` and
``Informed RRT*`` in :mod:`adp_ti.baselines.sampling`); a new baseline is one module with
one ``@BASELINES.register("name")`` line, imported by :mod:`adp_ti.baselines`, and the
experiments then compare it with ADP (:func:`adp_ti.experiments.comparison`).
"""

from __future__ import annotations

from ..registry import Registry

#: baseline name -> factory(terrain, **options), in registration order
BASELINES: Registry = Registry("baseline")


def make_baseline(name: str, terrain, **options):
    """The baseline planner ``name`` on ``terrain``; an unknown name raises
    :class:`~adp_ti.errors.ConfigError` listing the registered ones."""
    return BASELINES.get(name)(terrain, **options)


__all__ = ["BASELINES", "make_baseline"]
