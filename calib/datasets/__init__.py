"""Synthetic worlds and generators with a known answer (as scikit-learn keeps `datasets`): stand-in
piles, response worlds, synthetic grains, pile profiles and photos, and `snowcal synth`'s measurement
sets. Used by the tests, the benchmarks and `snowcal synth`; no production path reads them."""
