# A real building (Stage floor plan, ../shared/data/README.md): 40 x 18 m hospital section.
# Paths are relative to where egst runs (the repository root here).
# egst simulate floorplan:../shared/data/floorplans/hospital_section.png:40x18 --config configs/sim_floorplan.yaml --out rec

world: floorplan:../shared/data/floorplans/hospital_section.png:40x18
duration: 600.0       # the robot needs minutes to get around a building
seed: 0
