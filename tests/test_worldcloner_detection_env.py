"""Detection on the real DoorKeyChange env: silent while the world is unchanged, firing soon after injection.

The agent is a planner (breadth-first search on copies of the source-task env), i.e. a converged pre-novelty
policy: after the injection it keeps executing its source-task plan in the changed env, as PPO's frozen policy
would.
"""

from otta_lib.agents.worldcloner.detection import NoveltyDetector
from otta_lib.agents.worldcloner.imagination import model_feature_names, model_state
from otta_lib.agents.worldcloner.rules import RuleModel
from otta_lib.novgrid import make_novgrid_env

from planning import plan

SIZE, INJECTION = 6, 30


def test_detector_is_silent_before_the_injection_and_fires_just_after():
    env = make_novgrid_env("DoorKeyChange", size=SIZE, injection_episode=INJECTION)
    source_twin = make_novgrid_env("DoorKeyChange", size=SIZE, injection_episode=10**9)  # the same layouts, pre
    rules = RuleModel.for_names(model_feature_names(env.symbolic_layout))
    detector, learning, detections = NoveltyDetector(n=2), True, []
    plans = {}
    for episode in range(INJECTION + 10):
        layout = episode % 4  # a few layouts, revisited: the converged policy's familiar states
        env.reset(seed=layout)
        if layout not in plans:
            source_twin.reset(seed=layout)
            plans[layout] = plan(source_twin)
        if episode == INJECTION - 10:
            learning = False  # converged on the source task: rules frozen, detector on
        for action in plans[layout]:  # the source-task plan, whatever the env now does
            state = model_state(env.symbolic_features())
            _, reward, terminated, truncated, info = env.step(action)
            next_state = model_state(env.symbolic_features(), terminated, reward > 0)
            if learning:
                rules.update(state, action, next_state)
                continue
            predicted, rule = rules.predict_with_rule(state, action)
            if detector.observe(state, rule, predicted, next_state):
                detections.append((episode, info["phase"]))
                learning = True
            if terminated or truncated:
                break
    assert detections, "the novelty was never detected"
    assert all(phase == "post" for _, phase in detections), detections      # no false detection before
    assert detections[0][0] <= INJECTION + 1                                 # within two post-novelty episodes
