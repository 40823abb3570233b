"""clapmpc: coarse-to-fine, language-aligned robot manipulation."""

from clapmpc.errors import ClapmpcError

__version__ = "0.1.0"
__all__ = ["ClapmpcError", "__version__"]
