"""
The cell and its cost maps: scene, obstacles, eqs. (2)-(7) and the cost layers.

Owns ``scene`` (the one scene loader and schema), ``obstacles`` (eq. 5 boxes and cylinders),
``costmap`` (dense map and point queries), ``cost_layers`` (eqs. 2-7, ``LayeredCostmap``),
``sdf_units`` (eq. 3's unit), ``task_cost`` (a task's cost settings) and ``layers/`` (one module
per layer, the registry and ``combine``). Imports the core foundation and ``human``.
"""
