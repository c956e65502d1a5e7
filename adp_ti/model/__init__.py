"""The vehicle-terrain model, without Taichi: the vehicle (:mod:`.vehicle`), the gridded
terrain (:mod:`.terrain`), the motion primitives (:mod:`.primitives`), the eight cost
terms (:mod:`.costs`), Reeds-Shepp curves (:mod:`.reeds_shepp`), frames
(:mod:`.geometry`), and the planned path with its metrics (:mod:`.path`,
:mod:`.metrics`).  Everything above (evaluation, heuristics, search, the planner) builds
on these; nothing here imports from above."""
