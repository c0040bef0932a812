"""Fixtures of the formation-engine tests."""

from swarmctl.formation.blas import single_threaded_blas

single_threaded_blas()  # small dense matrices: a second BLAS thread only adds contention
