"""The matching flow: two meshes in, the deformation and the dense correspondence out (`ud2e match`).

`matcher` (Matcher, MatchOptions, MatchResult) runs the stages; `inputs` reads what a user passes, `refine` holds
the optional test-time optimizations, `maps` carries per-vertex values through a map, `files` writes the result
folder and `demo` matches the bundled pair.
"""

from ud2e.core.route import RouteOutcome, refine_route
from ud2e.match.matcher import MatchResult, Matcher, default_checkpoint
from ud2e.match.options import MatchOptions
from ud2e.mesh.frame import human_scale

__all__ = ["MatchOptions", "MatchResult", "Matcher", "RouteOutcome", "default_checkpoint", "human_scale", "refine_route"]
