"""VLM judge over an OpenAI-compatible endpoint. (OWNED BY THE FILTERS HELPER: being implemented.)"""

import dataclasses


@dataclasses.dataclass(frozen=True)
class VlmConfig:
    base_url: str = ""
    model: str = ""
    api_key: str = ""
