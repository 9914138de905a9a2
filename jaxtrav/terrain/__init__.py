"""Procedural and user terrains, and their safety labels."""
from jaxtrav.terrain.generator import (FAMILIES, IMPASSABLE, PALLET, RANGES, SPLITS, TEST_ONLY, TRAIN_ONLY,
                                       VAL_BEYOND, VAL_ONLY, Terrain, TerrainBank, TerrainFileError, generate, load_npz,
                                       make_bank, make_terrain, sample_layout, sample_params, save_npz,
                                       split_families)
from jaxtrav.terrain.safety import derive_hazard, derive_passable, path_mask

__all__ = ["FAMILIES", "IMPASSABLE", "PALLET", "RANGES", "SPLITS", "TEST_ONLY", "TRAIN_ONLY", "VAL_BEYOND", "VAL_ONLY",
           "Terrain", "TerrainBank", "TerrainFileError", "derive_hazard", "derive_passable", "generate",
           "load_npz", "make_bank", "make_terrain", "path_mask", "sample_layout", "sample_params", "save_npz",
           "split_families"]
