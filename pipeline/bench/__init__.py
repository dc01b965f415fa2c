"""Experiments, apart from the stages: the matching and scanning benchmarks (`fmgrasp
bench ...`), the pyFM adapter, and synthetic test shapes. Pure like the rest of
`pipeline`; they read ground truth freely, so no stage may import them."""
