"""Move a mesh into the normalized frame: bbox centre at the origin, longest side 2 * (1 - margin).

(OWNED BY THE SAMPLING HELPER: being implemented.)
"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class NormalizeConfig:
    margin: float = 0.01   # the longest side spans [-(1 - margin), 1 - margin]
