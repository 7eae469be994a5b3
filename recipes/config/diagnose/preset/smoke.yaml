# @package _global_
# Smoke: the csar smoke cells (32x32), the sim cell's cubes only, 2 scenes x 2 picks.
csar_preset: smoke
cells: [sim]
object_sets: [cubes]
num_scenes: 2
picks_per_scene: 2
