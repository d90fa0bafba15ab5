"""S-WAM models: hosts behind the host protocol, the tokenizer, image preprocessing."""

from sjax.models.backbone import Prefix
from sjax.models.hosts import Host, check_obs, make_host, make_standard_host, register_host
from sjax.models.layers import preprocess_images
from sjax.models.tokenizer import Tokenizer

__all__ = ["Host", "Prefix", "Tokenizer", "check_obs", "make_host", "make_standard_host",
           "preprocess_images", "register_host"]
