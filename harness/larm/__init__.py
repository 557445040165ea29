"""The LARM core: model, text formats, verifier, runtime, labeling sandbox, embeddings, drawing."""

from .model import ELSE, LARM, RewardEntry, Transition, infer_final_states
from .text import (
                   LARMParseError,
                   larm_from_dict,
                   larm_to_dict,
                   load_larm,
                   parse_larm,
                   parse_larm_json,
                   write_larm,
                   write_larm_json,
)

__all__ = ["ELSE", "LARM", "LARMParseError", "RewardEntry", "Transition", "infer_final_states",
           "larm_from_dict", "larm_to_dict", "load_larm", "parse_larm", "parse_larm_json",
           "write_larm", "write_larm_json"]
