"""NovGrid: novelty injection into MiniGrid, with the Chapter-3 novelty catalogue and its ontology.

>>> import gymnasium as gym, otta_lib
>>> env = gym.make("NovGrid/DoorKeyChange-6x6-v0", injection_episode=100)
>>> obs, info = env.reset(seed=0); info["phase"]
'pre'
"""

from otta_lib.novgrid.catalogue import EXEMPLARS, NOVELTIES, Novelty, get_novelty
from otta_lib.novgrid.envs import BASE_ENVS, LavaShortcutMazeEnv, TwoKeyDoorKeyEnv, make_base_env
from otta_lib.novgrid.injection import NoveltyInjection
from otta_lib.novgrid.objects import KeyedDoor
from otta_lib.novgrid.registration import (make_novgrid_env, make_novgrid_sb3_vec_env, make_novgrid_vec_env,
                                           novgrid_specs, register_novgrid_envs, registered_ids)
from otta_lib.novgrid.symbolic import SymbolicLayout, describe_features, symbolic_state

register_novgrid_envs()

__all__ = ["EXEMPLARS", "NOVELTIES", "Novelty", "get_novelty", "BASE_ENVS", "LavaShortcutMazeEnv",
           "TwoKeyDoorKeyEnv", "make_base_env", "NoveltyInjection", "KeyedDoor", "make_novgrid_env",
           "make_novgrid_sb3_vec_env", "make_novgrid_vec_env", "novgrid_specs", "register_novgrid_envs",
           "registered_ids", "SymbolicLayout", "describe_features", "symbolic_state"]
