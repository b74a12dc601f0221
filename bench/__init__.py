"""Benchmarks of vhma against baseline coders (``vhma bench``): metrics, baselines, rate-distortion."""
