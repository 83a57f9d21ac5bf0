"""Applications of the learned global embedding: retrieval, pose transfer and interpolation (`latent`).

The commands `ud2e retrieve`, `ud2e transfer` and `ud2e interpolate` run them.
"""

from ud2e.apps.latent import (Retrieval, blend_weights, cosine_similarity, decode_global, global_embedding,
                              interpolate, load_model, prepare_mesh, rank_by_similarity, retrieve, transfer_pose)

__all__ = ["Retrieval", "blend_weights", "cosine_similarity", "decode_global", "global_embedding", "interpolate",
           "load_model", "prepare_mesh", "rank_by_similarity", "retrieve", "transfer_pose"]
