"""Three Piece Assembly: piece_1 into the base, piece_2 over piece_1."""

from tasks.three_piece_assembly.task import ThreePieceAssembly

__all__ = ["ThreePieceAssembly"]
