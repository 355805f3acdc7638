"""The generation pipeline: recipes, work-unit planning, local / Ray executors, ``autopath-gen``.

``load_recipe(name_or_path, overrides)`` -> :class:`Recipe`; ``RunPlan`` splits a run into
shard-sized units whose worlds and queries derive only from (root seed, unit index);
``run(RunOptions(...))`` creates or resumes a dataset and executes the pending units.
"""

from autopath_data.pipeline.plan import RunPlan
from autopath_data.pipeline.recipe import Recipe, list_recipes, load_recipe
from autopath_data.pipeline.runner import RunOptions, run

__all__ = ["Recipe", "RunOptions", "RunPlan", "list_recipes", "load_recipe", "run"]
