"""The training data: objects and grasps, the generator, cleaning, split and data set IO.

Shapes: N samples, S sequences, F fingers (f1 index, f2 thumb, f3 middle), J joints.
"""

from .clean import CLEANING, DEFAULT_CLEANING, OutlierReport, apply_cleaning, clean_outliers, variable_names
from .dataset import (
    SCHEMA,
    SCHEMA_VERSION,
    SENSES,
    Dataset,
    DatasetFormatError,
    InitialGrasps,
    load_dataset,
    split_leave_one_object_out,
)
from .generator import GeneratorSettings, PhysicsStopSettings, generate_dataset
from .objects import DEFAULT_OBJECTS, GraspSamplerSettings, Grasps, ObjectFamily, ObjectSpec, family_candidates, sample_grasps

__all__ = [
    "DEFAULT_OBJECTS",
    "Dataset",
    "DatasetFormatError",
    "GeneratorSettings",
    "GraspSamplerSettings",
    "Grasps",
    "InitialGrasps",
    "ObjectFamily",
    "ObjectSpec",
    "OutlierReport",
    "PhysicsStopSettings",
    "SCHEMA",
    "SCHEMA_VERSION",
    "SENSES",
    "CLEANING",
    "DEFAULT_CLEANING",
    "apply_cleaning",
    "clean_outliers",
    "family_candidates",
    "generate_dataset",
    "load_dataset",
    "sample_grasps",
    "split_leave_one_object_out",
    "variable_names",
]
