"""Back end: GTSAM pose graph (batch and iSAM2), scan-to-map, loop closure, occupancy map."""
