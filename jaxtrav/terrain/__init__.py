"""Procedural and user terrains."""
from jaxtrav.terrain.generator import (FAMILIES, IMPASSABLE, PALLET, RANGES, Terrain, TerrainBank,
                                       TerrainFileError, generate, load_npz, make_bank, make_terrain,
                                       sample_params, save_npz)

__all__ = ["FAMILIES", "IMPASSABLE", "PALLET", "RANGES", "Terrain", "TerrainBank", "TerrainFileError", "generate",
           "load_npz", "make_bank", "make_terrain", "sample_params", "save_npz"]
