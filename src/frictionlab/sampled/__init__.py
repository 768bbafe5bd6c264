"""The digital servo loop: discrete observers, the one-sample step folded with mapaccum, the
sampling study."""

from .discrete import (DISCRETISATIONS, EULER_PARAM_NAMES, ZOH_PARAM_NAMES, check_discrete_stability,
                       check_step_stability, euler_stable_ts, observer_step_function, observer_vector, zoh_gains, zoh_matrices)
from .loop import (CARRY_NAMES, OUTPUT_NAMES, sample_step_function, sampled_loop_function, simulate_sampled,
                   simulate_scenario_case)
from .parametric import (SAMPLED_PARAM_NAMES, SampledStructure, carry_names, loop_function, reference_rows,
                         sampled_param_names, sampled_param_vector, sampled_structure, step_function)
from .plant_step import plant_step_function, substeps

__all__ = ["DISCRETISATIONS", "EULER_PARAM_NAMES", "ZOH_PARAM_NAMES", "check_discrete_stability",
           "check_step_stability", "euler_stable_ts",
           "observer_step_function", "observer_vector", "zoh_gains", "zoh_matrices", "CARRY_NAMES", "OUTPUT_NAMES",
           "sample_step_function", "sampled_loop_function", "simulate_sampled", "simulate_scenario_case", "plant_step_function", "substeps",
           "SAMPLED_PARAM_NAMES", "SampledStructure", "carry_names", "loop_function", "sampled_param_names", "reference_rows", "sampled_param_vector",
           "sampled_structure", "step_function"]
