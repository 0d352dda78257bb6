"""VAE reconstruction test (onnxruntime). (OWNED BY THE FILTERS HELPER: being implemented.)"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class VaeFilterConfig:
    enabled: bool = False
