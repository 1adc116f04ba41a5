# A cost layer list for `hacoll costmap --layers config/cost_layers.yaml` (docs/cost_layers.md).
# Entries are combined in order, starting from zero: add (cost += weight * layer), max (cost =
# max(cost, weight * layer)) or overwrite (cost = weight * layer where the layer knows the voxel).
# A string entry is name[:rule[:weight]]; a mapping also takes the layer's own options.
# This list is eq. (7) (the preset occ_sdf) plus a keep-out box around the robot's tool tray:
cost_layers:
  layers:
    - penetration                    # eq. (4) pencost = occH * sdfH
    - obstacles                      # eq. (5)
    - name: keepout                  # the scene's keepout boxes and these
      rule: max
      weight: 1.0
      cost: 2.0                      # value inside a box (eq. 7's largest cost)
      boxes:
        - {name: tool_tray, center: [0.55, -0.25, 0.10], size: [0.20, 0.20, 0.20]}
