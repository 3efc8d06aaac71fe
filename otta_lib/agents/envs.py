"""The environments of a run's task, built from its :class:`~otta_lib.experiments.spec.RunSpec`.

Every agent family trains in :func:`make_train_venv` and is evaluated in :func:`make_eval_env`, each with the
wrappers the family needs (the observation it learns from, DIAYN's skill, ...): both envs are the same task, the
training one with the novelty injected at global step ``spec.pre_steps``, the evaluation one with its phase set
by the recorder.
"""

from __future__ import annotations

from otta_lib.agents.ppo import flat_image_wrappers


def observation_wrappers(spec) -> tuple:
    """The thesis's observation of ``spec``'s task: the flattened view on NovGrid, the state on dm_control."""
    return () if spec.is_control else flat_image_wrappers()


def env_kwargs(spec) -> dict:
    """The NovGrid env's keyword arguments a spec sets (the episode step limit)."""
    return {} if spec.max_episode_steps is None else {"max_steps": spec.max_episode_steps}


def make_eval_env(spec, wrappers: tuple | None = None):
    """One env of ``spec``'s task whose phase the caller sets (``set_next_phase``), wrapped in ``wrappers`` (by
    default the task's :func:`observation_wrappers`)."""
    from otta_lib.control.registry import make_control_env
    from otta_lib.novgrid import make_novgrid_env

    wrappers = observation_wrappers(spec) if wrappers is None else wrappers

    if spec.is_control:
        env = make_control_env(spec.novelty, injection_step=spec.pre_steps)
    else:
        env = make_novgrid_env(spec.novelty, spec.env, spec.size, injection_step=spec.pre_steps, **env_kwargs(spec))
    env.drive_phase_externally()
    for wrapper in wrappers:
        env = wrapper(env)
    return env


def make_train_venv(spec, wrappers: tuple | None = None):
    """The SB3 vector env of ``spec.n_envs`` sub-envs, each wrapped in ``wrappers`` (by default the task's
    :func:`observation_wrappers`), with global injection at ``spec.pre_steps``; its ``phase`` is the current one."""
    from otta_lib.control.registry import make_control_sb3_vec_env
    from otta_lib.novgrid import make_novgrid_sb3_vec_env

    wrappers = observation_wrappers(spec) if wrappers is None else wrappers

    if spec.is_control:
        return make_control_sb3_vec_env(spec.novelty, spec.n_envs, injection_step=spec.pre_steps, wrappers=wrappers)
    return make_novgrid_sb3_vec_env(spec.novelty, spec.n_envs, spec.env, spec.size, injection_step=spec.pre_steps,
                                    wrappers=wrappers, **env_kwargs(spec))
