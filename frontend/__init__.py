"""Learned front end: sliding window, scan generator, pose head with covariance, training."""
