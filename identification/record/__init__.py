"""The calibration record: one calibration as one value, written to and read from a directory.

    record = CalibrationRecord.from_calibration(robot, calibration)   # in memory, nothing written
    record.write("out")        # out/calibrated.urdf, nominal.urdf, report.json, poses.csv
    CalibrationRecord.read("out") == record                           # True

* :mod:`.values`: the small values the record is made of (``RobotRecord``, ``Estimate``...);
* :mod:`.build`: the record computed once from a :class:`~identification.workflow.Calibration`;
* :mod:`.schema`: report.json, its names, version and parse with the migrations from older
  versions; every key is described in docs/report-json.md;
* :mod:`.files`: the directory, written all or none and read back with every file checked
  (:mod:`identification.integrity`);
* :mod:`.calibration`: :class:`CalibrationRecord` and its doors.
"""

from .calibration import CalibrationRecord, as_record, check_directory, read_calibration, write_calibration
from .files import CalibrationDirectoryError, read_measurement_record, read_robot_record
from .schema import (
    CALIBRATED_URDF,
    NOMINAL_URDF,
    READ_VERSIONS,
    REPORT_JSON,
    SCHEMA,
    SCHEMA_VERSION,
    SIDE_FILES,
    RecordFileError,
)
from .values import (
    CandidateRecord,
    DataRecord,
    Estimate,
    InitialRecord,
    MeasurementRecord,
    ModelRecord,
    Observability,
    OutlierRejection,
    RegistrationRecord,
    ResidualStatistics,
    RobotRecord,
)

__all__ = [
    "SCHEMA",
    "SCHEMA_VERSION",
    "READ_VERSIONS",
    "REPORT_JSON",
    "CALIBRATED_URDF",
    "NOMINAL_URDF",
    "SIDE_FILES",
    "CalibrationRecord",
    "CandidateRecord",
    "DataRecord",
    "ModelRecord",
    "Estimate",
    "InitialRecord",
    "MeasurementRecord",
    "Observability",
    "OutlierRejection",
    "CalibrationDirectoryError",
    "RecordFileError",
    "RegistrationRecord",
    "ResidualStatistics",
    "RobotRecord",
    "as_record",
    "check_directory",
    "read_calibration",
    "read_measurement_record",
    "read_robot_record",
    "write_calibration",
]
