"""Export a results root as a BIDS dataset (``swarm-study export-bids ROOT --out DIR``).

Why BIDS: a shared, validated layout with a machine-readable data dictionary (the JSON
sidecars) lets another lab read the study's data without our code, and ``bids-validator``
checks it. The export reads the results root read-only (participant data are never changed)
and writes a new folder through :func:`core.fsio.staged_dir`, so a crash or a full disk leaves
no half-written dataset looking complete. The one file it keeps in the results root is the
label file (below); ``--out`` inside the results root is refused.

What is written (one session, ``ses-01``; file names follow BIDS entity order)::

    dataset_description.json  README.md
    participants.tsv/.json               one row per participant (demographics, condition order)
    phenotype/nasa_tlx.tsv/.json         raw ratings, the 15 pair choices (and their order), scores
    phenotype/sus.tsv/.json              the ten items and the score, per interface
    phenotype/final.tsv/.json            preference and motion sickness (comments: opt-in)
    sub-01/ses-01/beh/sub-01_ses-01_task-course1_acq-body_run-1_beh.tsv/.json     samples.csv
    sub-01/ses-01/beh/sub-01_ses-01_task-course1_acq-body_run-1_events.tsv/.json  events.csv
    sub-01/ses-01/motion/sub-01_ses-01_task-course1_tracksys-<sys>_acq-body_run-1_motion.tsv/.json
                                                                       and ..._channels.tsv
    sub-01/ses-01/beh/sub-01_ses-01_task-course1_acq-body_run-1_frames.tsv/.json  frames.csv
    sub-01/ses-01/beh/sub-01_ses-01_task-course1_acq-body_run-1_inputlatency.tsv/.json
                                                                 input_latency.csv
    .bidsignore                          the frame logs (no BIDS suffix describes them)

The participant's display's frame log (one row per headset or mirror frame: its display time,
timing, render times and the ticks it showed; one row per input sample that changed the
command, with its input-to-photon latency) goes beside the run's behavioural files. BIDS has no
suffix for irregularly timed frames (``_physio`` needs a fixed rate), so the two tables carry
``_frames`` and ``_inputlatency`` with full sidecars and are listed in ``.bidsignore``, which
the validator honours. Their times are seconds since the run's first frame (the console's clock
since boot is not exported).

``task`` is the course, ``acq`` the interface, ``run`` counts the exported runs of one
course and interface in the order flown. Phenotype files hold one row per participant (the
validator indexes them by ``participant_id``), so each interface has its own columns.

BIDS-Motion holds the body signals of body runs (the ``raw_*`` device columns), one file per
tracking system: the torso IMU (LPMS-B2: torso inclination) and the headset with its
controllers (Quest 3S: head yaw, hand height and separation). Every signal is resampled by the
run loop onto the 100 Hz simulation tick, so each file's first channel is the sample latency.

Pseudonymity: participants are labelled ``sub-01``, ``sub-02``... in ledger order. A label
is given once and kept in the results root (``bids-labels.json``, replaced atomically under the
root's lock, :func:`subject_labels`), so every export of a study names a person by the same
label: a participant who withdraws or cannot be read is left out and leaves a gap, and a
number is never given again, not even when a label was removed from the file by hand. The
original ids, run ids (they hold the time of day), experimenters, consent records, dates and
file paths are never written. Ages above 89 are written as 89 (the HIPAA safe-harbour bin).
Free-text comments may identify a person and are left out unless asked for. The key linking
``P`` ids to ``sub`` labels is written only where the caller asks (:func:`write_key`), which
must be outside the dataset.

The sidecars are the data dictionary: every column written has a description there. The text
comes from the tables in this module, which follow docs/design.md section 7 (the run-folder
contract) and :mod:`study.records.questionnaires`.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from core.errors import LogError, SwarmStudyError
from core.fsio import atomic_write_json, staged_dir
from core.kinds import INTERFACES
from sim.provenance import software_info
from sim.runfolder import SAMPLES_NAME, FrameLogTables, RunFolder, read_run
from study.records.participants import (
    Participant,
    RecordError,
    ResultsRoot,
    validate_participant_id,
)
from study.records.protocol import FREE_PRACTICE, PRACTICE_RUN, RECORDED_RUN, Step
from study.records.questionnaires import (
    DEMOGRAPHIC_CHOICES,
    FINAL_OPTION_LABELS,
    FINAL_OPTIONS,
    FINAL_QUESTIONS,
    SUS_ITEMS,
    TLX_KEYS,
    TLX_PAIRS,
    TLX_SUBSCALES,
    FinalResponse,
    SUSResponse,
    TLXResponse,
)

log = logging.getLogger(__name__)

LABELS_NAME = "bids-labels.json"  # in the results root: each participant's sub- label, kept
LABELS_SCHEMA = 1
_SUB_RE = re.compile(r"sub-([0-9]+)")
BIDS_VERSION = "1.10.0"  # tracksys- (BIDS-Motion) needs 1.9 or later
SESSION = "01"
NA = "n/a"
MAX_AGE = 89  # older ages are binned to 89 (privacy)
INTERFACE_NAMES = {"body": "body motion", "transmitter": "RC transmitter"}


class BidsError(SwarmStudyError):
    """The dataset cannot be exported (a used output folder, an unreadable results root)."""


# ----------------------------------------------------------------------------------------------
# The data dictionary: what each exported column means.

_AXIS = {"x": "x (east)", "y": "y (north)", "z": "z (up)"}


def sample_columns_dictionary(columns: Sequence[str]) -> dict[str, dict[str, Any]]:
    """A sidecar entry for every ``samples.csv`` column (the run-folder contract)."""
    fixed: dict[str, dict[str, Any]] = {
        "t": {"Description": "Time since the run's start event (simulation tick).", "Units": "s"},
        "u_fwd": {
            "Description": "Delivered forward velocity command, in the focal frame (the "
            "horizontal first-person view heading), after the input-fault gate.",
            "Units": "m/s",
        },
        "u_lat": {
            "Description": "Delivered lateral velocity command (positive to the right), focal "
            "frame.",
            "Units": "m/s",
        },
        "u_vert": {
            "Description": "Delivered vertical velocity command, world frame.",
            "Units": "m/s",
        },
        "u_yaw": {
            "Description": "Delivered yaw-rate command of the first-person view.",
            "Units": "deg/s",
        },
        "u_rho": {"Description": "Delivered target spacing of the swarm (rho*).", "Units": "m"},
        "heading": {
            "Description": "Heading of the first-person view, counter-clockwise from +x.",
            "Units": "deg",
        },
        "focal": {"Description": "Index (0-based) of the focal agent whose view is shown."},
        "cx": {
            "Description": "Centroid x of the connected swarm (n/a: none connected).",
            "Units": "m",
        },
        "cy": {
            "Description": "Centroid y of the connected swarm (n/a: none connected).",
            "Units": "m",
        },
        "cz": {
            "Description": "Centroid z of the connected swarm (n/a: none connected).",
            "Units": "m",
        },
    }
    raw = {
        "raw_theta": ("Body: sagittal torso inclination from the torso IMU (+ forward).", "deg"),
        "raw_phi": ("Body: lateral torso inclination from the torso IMU (+ right).", "deg"),
        "raw_psi": ("Body: headset yaw, counter-clockwise seen from above.", "deg"),
        "raw_h": ("Body: mean height of the two hand controllers, world frame.", "m"),
        "raw_s": ("Body: distance between the two hand controllers.", "m"),
        "raw_fwd": ("Transmitter: forward stick (right stick, vertical), -1..1.", None),
        "raw_lat": ("Transmitter: lateral stick (right stick, horizontal), -1..1.", None),
        "raw_thr": ("Transmitter: throttle stick (left stick, vertical, centre 0), -1..1.", None),
        "raw_yaw": ("Transmitter: yaw stick (left stick, horizontal), -1..1.", None),
        "raw_knob": ("Transmitter: spacing knob, -1..1.", None),
    }
    out: dict[str, dict[str, Any]] = {}
    for col in columns:
        if col in fixed:
            out[col] = fixed[col]
        elif col in raw:
            desc, unit = raw[col]
            out[col] = {"Description": desc + " n/a while the device gave no usable sample."}
            if unit:
                out[col]["Units"] = unit
        elif col.startswith("raw_u_") and f"u_{col[6:]}" in fixed:
            base = fixed[f"u_{col[6:]}"]
            out[col] = {
                "Description": "The command the mapping produced from the device signals, "
                "before the input-fault gate (n/a during a fault): "
                + base["Description"]
                .replace("Delivered ", "")
                .replace(", after the input-fault gate", ""),
                "Units": base["Units"],
            }
        elif (m := re.fullmatch(r"([xyzs])(\d+)", col)) is not None:
            kind, i = m.group(1), int(m.group(2))
            if kind == "s":
                out[col] = {
                    "Description": f"Status of agent {i}.",
                    "Levels": {"0": "connected", "1": "disconnected", "2": "crashed"},
                }
            else:
                out[col] = {"Description": f"Position {_AXIS[kind]} of agent {i}.", "Units": "m"}
        elif col.startswith("raw_"):
            out[col] = {"Description": f"Raw device value {col[4:]!r} as logged by the console."}
        else:
            out[col] = {"Description": f"Sample column {col!r} of the console's log."}
    return out


EVENT_LEVELS = {
    "start": "The run started (t = 0).",
    "finish": "The swarm's centroid crossed the finish plane.",
    "gate": "The centroid crossed a gate plane; x, y, z: the interpolated crossing point.",
    "star": "An agent collected a star.",
    "crash": "An agent crashed (touched a wall or another agent) and was removed.",
    "disconnect": "An agent left the connected swarm.",
    "reconnect": "An agent rejoined the connected swarm.",
    "focal": "The view moved to another focal agent.",
    "fault": "Input stopped: the swarm got zero velocity until the input was restored.",
    "resume": "Input restored after a fault.",
    "timeout": "The run reached its time limit.",
    "abort": "The experimenter (or a fault that cannot recover) stopped the run.",
    "end": "Free practice ended by the experimenter.",
    "respawn": "Free practice: every agent had crashed; the swarm is back at the start.",
}

EVENTS_DICTIONARY: dict[str, dict[str, Any]] = {
    "onset": {"Description": "Time of the event since the run's start event.", "Units": "s"},
    "duration": {"Description": "Events are instantaneous (0).", "Units": "s"},
    "trial_type": {"Description": "The event.", "Levels": EVENT_LEVELS},
    "agent": {"Description": "Index (0-based) of the agent concerned; -1: none."},
    "gate": {"Description": "Gate number (1-based, G1 = 1); -1: none."},
    "star": {"Description": "Star index (0-based) on the course; -1: none."},
    "x": {"Description": "Event position x (world frame; n/a: none).", "Units": "m"},
    "y": {"Description": "Event position y (world frame; n/a: none).", "Units": "m"},
    "z": {"Description": "Event position z (world frame, up; n/a: none).", "Units": "m"},
}


_FRAME_TIME = "Seconds since the predicted display time of the run's first frame."
FRAMES_DICTIONARY: dict[str, dict[str, Any]] = {
    "frame": {"Description": "Frame number in submission order (0-based)."},
    "period": {"Description": "The display period the runtime predicted for this frame "
               "(the desktop mirror: its target period).", "Units": "ms"},
    "display_time": {"Description": "Predicted display time of the frame. " + _FRAME_TIME,
                     "Units": "s"},
    "wait_time": {"Description": "When the frame was waited for (xrWaitFrame returned; the "
                  "mirror: when it began). " + _FRAME_TIME, "Units": "s"},
    "begin_time": {"Description": "When the frame was begun (xrBeginFrame returned). "
                   + _FRAME_TIME, "Units": "s"},
    "end_time": {"Description": "When the frame was ended (xrEndFrame returned; the mirror: "
                 "when the image was handed to the window system). " + _FRAME_TIME, "Units": "s"},
    "render_left": {"Description": "CPU time of the left eye's draw calls (the mirror: of its "
                    "whole image); n/a: not drawn.", "Units": "ms"},
    "render_right": {"Description": "CPU time of the right eye's draw calls; n/a: not drawn.",
                     "Units": "ms"},
    "should_render": {"Description": "Whether the runtime asked for the frame to be rendered.",
                      "Levels": {"1": "yes", "0": "no"}},
    "rendered": {"Description": "Whether a new image was submitted.",
                 "Levels": {"1": "yes", "0": "no"}},
    "tick_a": {"Description": "The earlier of the two simulation ticks blended (the row "
               "number in the run's _beh.tsv, 0-based); n/a: not rendered."},
    "tick_b": {"Description": "The later tick blended."},
    "blend": {"Description": "Weight of tick_b: the swarm shown is (1 - blend) tick_a + blend "
              "tick_b, at its predicted display time."},
    "shown_tick": {"Description": "The newest tick the frame shows."},
    "shown_sim_time": {"Description": "The simulation time shown (the _beh.tsv time axis).",
                       "Units": "s"},
    "newest_tick": {"Description": "The newest tick computed when the frame was prepared."},
    "held": {"Description": "1: the simulation was late and the frame showed its newest tick.",
             "Levels": {"1": "held", "0": "on time"}},
}  # fmt: skip
LATENCY_DICTIONARY: dict[str, dict[str, Any]] = {
    "tick": {"Description": "The first tick whose command a new input sample changed (the row "
             "number in the run's _beh.tsv, 0-based)."},
    "input_time": {"Description": "The input sample's own time (the newest of the body "
                   "sample's device times). " + _FRAME_TIME, "Units": "s"},
    "frame": {"Description": "The first frame showing that tick or a later one (the frame "
              "column of _frames.tsv)."},
    "display_time": {"Description": "That frame's predicted display time. " + _FRAME_TIME,
                     "Units": "s"},
    "latency": {"Description": "Input-to-photon latency: display_time - input_time.",
                "Units": "ms"},
}  # fmt: skip
BIDSIGNORE = "*_frames.tsv\n*_frames.json\n*_inputlatency.tsv\n*_inputlatency.json\n"


def _frame_rows(log: FrameLogTables) -> tuple[list[list[Any]], list[list[Any]]]:
    """The frame log as rows of :data:`FRAMES_DICTIONARY` and :data:`LATENCY_DICTIONARY`, times
    from the first frame's display time."""
    f, lat = log.frames, log.latency
    t0 = float(f["display_t"].iloc[0]) if len(f) else 0.0

    def ts(v: Any) -> float | None:
        x = float(v)
        return round(x - t0, 6) if math.isfinite(x) else None

    frames = [
        [
            _int_or_na(r.frame), _float_or_na(r.period_ms), ts(r.display_t), ts(r.wait_t),
            ts(r.begin_t), ts(r.end_t), _float_or_na(r.render_left_ms),
            _float_or_na(r.render_right_ms), _int_or_na(r.should_render), _int_or_na(r.rendered),
            _int_or_na(r.tick_a), _int_or_na(r.tick_b), _float_or_na(r.blend),
            _int_or_na(r.shown_tick), _float_or_na(r.shown_t), _int_or_na(r.newest_tick),
            _int_or_na(r.held),
        ]
        for r in f.itertuples()
    ]  # fmt: skip
    latency = [
        [_int_or_na(r.tick), ts(r.input_t), _int_or_na(r.frame), ts(r.display_t),
         _float_or_na(r.latency_ms)]
        for r in lat.itertuples()
    ]  # fmt: skip
    return frames, latency


@dataclass(frozen=True)
class MotionChannel:
    column: str  # the samples.csv column
    name: str
    component: str
    type: str
    tracked_point: str
    units: str
    description: str


@dataclass(frozen=True)
class TrackingSystem:
    label: str  # the tracksys- entity
    name: str
    manufacturer: str
    model: str
    channels: tuple[MotionChannel, ...]


MOTION_CHANNEL_TYPES = (
    "ACCEL", "ANGACCEL", "GYRO", "JNTANG", "LATENCY", "MAGN", "MISC", "ORNT", "POS", "VEL",
)  # fmt: skip
LATENCY = MotionChannel(
    "t", "latency", "n/a", "LATENCY", "n/a", "s", "Time since the run's start event."
)
TRACKING_SYSTEMS: tuple[TrackingSystem, ...] = (
    TrackingSystem(
        "imu",
        "Torso IMU",
        "LP-Research",
        "LPMS-B2",
        (
            LATENCY,
            MotionChannel(
                "raw_phi",
                "torso_phi",
                "x",
                "ORNT",
                "Torso",
                "deg",
                "Lateral torso inclination about the forward axis (+ right), from the IMU's "
                "orientation relative to the calibrated upright.",
            ),
            MotionChannel(
                "raw_theta",
                "torso_theta",
                "y",
                "ORNT",
                "Torso",
                "deg",
                "Sagittal torso inclination about the lateral axis (+ forward).",
            ),
        ),
    ),
    TrackingSystem(
        "quest",
        "Headset and hand controllers (OpenXR)",
        "Meta",
        "Quest 3S",
        (
            LATENCY,
            MotionChannel(
                "raw_psi",
                "head_yaw",
                "z",
                "ORNT",
                "Head",
                "deg",
                "Headset yaw in the tracking space, counter-clockwise seen from above.",
            ),
            MotionChannel(
                "raw_h",
                "hands_height",
                "z",
                "POS",
                "Hands",
                "m",
                "Mean height of the left and right controller grips (z up).",
            ),
            MotionChannel(
                "raw_s",
                "hands_separation",
                "n/a",
                "MISC",
                "Hands",
                "m",
                "Distance between the left and right controller grips.",
            ),
        ),
    ),
)


def _tlx_columns(iface: str) -> dict[str, dict[str, Any]]:
    label = INTERFACE_NAMES[iface]
    out: dict[str, dict[str, Any]] = {}
    for s in TLX_SUBSCALES:
        out[f"{iface}_{s.key}"] = {
            "LongName": f"{s.title} rating, {label}",
            "Description": f"{s.question} {s.description} Rated on 21 marks, 0..100 in steps "
            f"of 5 ({s.low_anchor} = 0, {s.high_anchor} = 100).",
        }
    for s in TLX_SUBSCALES:
        out[f"{iface}_{s.key}_weight"] = {
            "LongName": f"{s.title} weight, {label}",
            "Description": "Times this subscale was chosen in the 15 pairwise comparisons "
            "(0..5; the six weights sum to 15).",
            "Derivative": True,
        }
    for a, b in TLX_PAIRS:
        key = f"{iface}_pair_{a}_{b}"
        out[f"{key}_choice"] = {
            "Description": f"{label}: the subscale chosen in the pair {a}/{b} (the answer to "
            "'Which of the two contributed more to the workload of the task?').",
            "Levels": {a: a, b: b},
        }
        out[f"{key}_order"] = {
            "Description": f"{label}: position (1..15) at which the pair {a}/{b} was shown "
            "(the pairs were shown in random order)."
        }
        out[f"{key}_left"] = {
            "Description": f"{label}: the subscale of the pair {a}/{b} shown on the left.",
            "Levels": {a: a, b: b},
        }
    out[f"{iface}_weighted"] = {
        "LongName": f"Weighted NASA-TLX, {label}",
        "Description": "sum(rating x weight) / 15, 0..100.",
        "Derivative": True,
    }
    out[f"{iface}_raw"] = {
        "LongName": f"Raw NASA-TLX, {label}",
        "Description": "Mean of the six ratings, 0..100.",
        "Derivative": True,
    }
    return out


def _sus_columns(iface: str) -> dict[str, dict[str, Any]]:
    label = INTERFACE_NAMES[iface]
    out: dict[str, dict[str, Any]] = {}
    for i, text in enumerate(SUS_ITEMS, start=1):
        out[f"{iface}_item{i:02d}"] = {
            "LongName": f"SUS item {i}, {label}",
            "Description": f"{text} (1 = strongly disagree .. 5 = strongly agree)",
            "Levels": {str(v): str(v) for v in range(1, 6)},
        }
    out[f"{iface}_sus"] = {
        "LongName": f"SUS score, {label}",
        "Description": "Odd items score answer - 1, even items 5 - answer; the sum x 2.5 (0..100).",
        "Derivative": True,
    }
    return out


_SESSION_COLUMN = {"session_id": {"Description": "The session (one per participant)."}}

PHENOTYPE_TOOLS: dict[str, str] = {
    "nasa_tlx": "Weighted NASA Task Load Index (Hart and Staveland 1988): six subscales rated "
    "0..100, weighted by 15 pairwise comparisons; filled after each interface block.",
    "sus": "System Usability Scale (Brooke 1996): ten items 1..5; filled after each interface "
    "block.",
    "final": "Final questions after both blocks: interface preference and which interface "
    "caused more motion sickness.",
}


def phenotype_dictionary(tool: str, comments: bool = False) -> dict[str, Any]:
    """The sidecar of ``phenotype/<tool>.tsv`` (its instrument and every column)."""
    cols: dict[str, Any] = {"participant_id": {"Description": "Pseudonymous participant id."}}
    cols.update(_SESSION_COLUMN)
    if tool == "nasa_tlx":
        for iface in INTERFACES:
            cols.update(_tlx_columns(iface))
    elif tool == "sus":
        for iface in INTERFACES:
            cols.update(_sus_columns(iface))
    elif tool == "final":
        levels = {o: FINAL_OPTION_LABELS[o] for o in FINAL_OPTIONS}
        cols["preference"] = {"Description": FINAL_QUESTIONS["preference"], "Levels": levels}
        cols["more_sickness"] = {"Description": FINAL_QUESTIONS["more_sickness"], "Levels": levels}
        if comments:
            cols["comments"] = {"Description": FINAL_QUESTIONS["comments"] + " Free text."}
    else:
        raise KeyError(tool)
    return {"MeasurementToolMetadata": {"Description": PHENOTYPE_TOOLS[tool]}, **cols}


def participants_dictionary() -> dict[str, Any]:
    choice = {c.key: c for c in DEMOGRAPHIC_CHOICES}

    def levels(key: str) -> dict[str, str]:
        return {o: o for o in choice[key].options}

    return {
        "participant_id": {"Description": "Pseudonymous participant id (sub-01, sub-02... in "
                           "the order of registration, kept across exports; a missing number "
                           "is a participant not in this export)."},
        "species": {"Description": "Binomial species name."},
        "age": {"Description": f"Age in years (ages above {MAX_AGE} are written as "
                f"{MAX_AGE}).", "Units": "year"},
        "gender": {"Description": choice["gender"].question, "Levels": levels("gender")},
        "handedness": {"Description": choice["handedness"].question,
                       "Levels": levels("handedness")},
        "vr_experience": {"Description": choice["vr_experience"].question,
                          "Levels": levels("vr_experience")},
        "drone_experience": {"Description": choice["drone_experience"].question,
                             "Levels": levels("drone_experience")},
        "gaming_experience": {"Description": choice["gaming_experience"].question,
                              "Levels": levels("gaming_experience")},
        "first_interface": {
            "Description": "The interface of the first block (counterbalanced: alternating "
            "between consecutive participants).",
            "Levels": {i: INTERFACE_NAMES[i] for i in INTERFACES},
        },
        "synthetic": {
            "Description": "Whether the participant is synthetic (generated by swarm-study "
            "demo; no person took part).",
            "Levels": {"true": "synthetic", "false": "a person"},
        },
    }  # fmt: skip


PARTICIPANT_COLUMNS = tuple(participants_dictionary())


# ----------------------------------------------------------------------------------------------
# Writing


@dataclass(frozen=True)
class ExportedRun:
    subject: str
    task: str
    acq: str
    run: int
    kind: str  # the protocol step kind (recorded_run, practice_run, free_practice)
    samples: int
    files: tuple[str, ...]  # relative to the dataset root


@dataclass
class BidsExport:
    out: Path
    subjects: dict[str, str]  # original participant id -> sub label (keep it out of `out`)
    runs: list[ExportedRun] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)


def _cell(v: Any) -> str:
    if v is None:
        return NA
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            return NA
        return repr(v)
    text = str(v)
    if text == "":
        return NA
    # A tab or a newline would break the row; BIDS TSV has no quoting.
    return re.sub(r"[\t\r\n]+", " ", text)


class _Writer:
    """Writes files under the staging folder and remembers what it wrote."""

    def __init__(self, stage: Path) -> None:
        self.stage = stage
        self.files: list[str] = []

    def text(self, rel: str, text: str) -> None:
        path = self.stage / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        self.files.append(rel)

    def json(self, rel: str, data: Mapping[str, Any]) -> None:
        self.text(rel, json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n")

    def tsv(self, rel: str, header: Sequence[str] | None, rows: Iterable[Sequence[Any]]) -> None:
        self.text(rel, _tsv_text(header, rows))


def _tsv_text(header: Sequence[str] | None, rows: Iterable[Sequence[Any]]) -> str:
    """A tab-separated table (``n/a`` for a missing cell), one line each, ending in a newline."""
    lines = [] if header is None else ["\t".join(header)]
    lines += ["\t".join(_cell(v) for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def _label(text: str) -> str:
    """A BIDS label (alphanumeric only) from a course id."""
    label = re.sub(r"[^A-Za-z0-9]", "", text)
    if not label:
        raise BidsError(f"course id {text!r} gives no BIDS label")
    return label


def _csv_to_tsv(text: str) -> str:
    """Comma-separated lines (no quoting, as the logger writes them) as tab-separated ones with
    ``n/a`` in every empty cell. Plain ``str.replace`` passes: a regex over a run's megabytes
    takes a second. Two passes over ``,,`` fill runs of empty cells (the first pass fills every
    other one)."""
    text = f"\n{text}\n".replace(",,", ",n/a,").replace(",,", ",n/a,")
    text = text.replace("\n,", "\nn/a,").replace(",\n", ",n/a\n")
    return text[1:-1].replace(",", "\t")


def _sample_lines(rf: RunFolder) -> tuple[list[str], list[str]]:
    """The header and rows of ``samples.csv`` as the text the logger wrote (so the export is
    exact, digit for digit), limited to the rows :func:`sim.runfolder.read_run` accepted (a
    torn last line is left out as it is there), as tab-separated lines with ``n/a`` for an
    empty cell. Done on the whole text at once: per-cell Python would take seconds a run."""
    path = rf.path / SAMPLES_NAME
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{path}: cannot be read again ({exc})") from exc
    text = text.replace("\r\n", "\n")
    head, _, body = text.partition("\n")
    header = head.strip().split(",")
    n = len(rf.samples)
    if header != list(rf.samples.columns):
        raise LogError(f"{path}: changed while it was exported")
    if "\t" in body:
        raise LogError(f"{path}: holds a tab character")
    lines = body.split("\n", n)[:n]
    if len(lines) < n:
        raise LogError(f"{path}: changed while it was exported")
    rows = _csv_to_tsv("\n".join(lines)).split("\n")
    width = len(header) - 1
    if any(r.count("\t") != width for r in rows):
        raise LogError(f"{path}: a row has the wrong number of fields")
    return header, rows


def _course_label(rf: RunFolder, step: Step) -> str:
    course = rf.meta.get("course_id") or rf.meta.get("course") or step.course or "course"
    return _label(str(course))


def _sampling_frequency(rf: RunFolder) -> float:
    cfg = rf.meta.get("config")
    dt = cfg.get("dt") if isinstance(cfg, Mapping) else None
    if isinstance(dt, (int, float)) and not isinstance(dt, bool) and dt > 0:
        return round(1.0 / float(dt), 9)
    t = rf.t
    if len(t) > 1:
        return round((len(t) - 1) / float(t[-1] - t[0]), 9)
    raise LogError(f"{rf.path / 'meta.json'}: no config.dt to give the sampling rate")


_KIND_TEXT = {
    RECORDED_RUN: "recorded run",
    PRACTICE_RUN: "practice traversal (not recorded in the paper's analysis)",
    FREE_PRACTICE: "free practice with the experimenter's guidance (ended by the experimenter)",
}


def _task_description(step: Step, iface: str, course: str) -> str:
    return (
        f"Fly a simulated swarm of drones through course {course} with the {INTERFACE_NAMES[iface]}"
        f" interface, seeing only the first-person view of the focal drone: "
        f"{_KIND_TEXT.get(step.kind, step.kind)}."
    )


_INSTRUCTIONS = (
    "Fly the swarm through every gate to the finish, collecting stars and keeping the swarm "
    "together."
)
_FREE_PRACTICE_INSTRUCTIONS = (
    "Practise flying the swarm freely until the experimenter ends the practice."
)
_FRAMES_ABOUT = "The participant's display: one row per frame it submitted."
_LATENCY_ABOUT = (
    "One row per input sample that changed the command: the first frame showing it and the "
    "input-to-photon latency."
)
_MOTION_ABOUT = (
    "Device signals as the run loop read them at each simulation tick (the newest sample of each "
    "device, so at the tick rate); n/a while the device gave no usable sample."
)
_CHANNELS_HEADER = ("name", "component", "type", "tracked_point", "units", "description")


def _task_info(step: Step, iface: str, task: str) -> dict[str, Any]:
    """The task fields every sidecar of a run starts with."""
    free = step.kind == FREE_PRACTICE
    return {
        "TaskName": task,
        "TaskDescription": _task_description(step, iface, task),
        "Instructions": _FREE_PRACTICE_INSTRUCTIONS if free else _INSTRUCTIONS,
    }


def _run_info(step: Step, rf: RunFolder, iface: str, synthetic: bool) -> dict[str, Any]:
    """The run's provenance and outcome for the ``_beh.json`` sidecar (fields it lacks left out)."""
    summary = rf.meta.get("summary")
    completion = summary.get("completion_time_s") if isinstance(summary, Mapping) else None
    info = {
        "SoftwareVersions": f"swarm-study {software_info()['version']}",
        "Interface": iface,
        "RunKind": step.kind,
        "RunOutcome": rf.meta.get("outcome"),
        "Seed": rf.meta.get("seed"),
        "CourseVersion": rf.meta.get("course_version"),
        "CourseSha256": rf.meta.get("course_sha256"),
        "AgentCount": rf.n_agents,
        "CompletionTime": completion,
        "Synthetic": synthetic,
    }
    return {k: v for k, v in info.items() if v is not None}


def _display_name(rf: RunFolder) -> str:
    """The display the run was shown on, as its quality block names it (``n/a`` without one)."""
    quality = rf.meta.get("quality")
    frames = quality.get("frames") if isinstance(quality, Mapping) else None
    return str(frames.get("display")) if isinstance(frames, Mapping) else NA


def _motion_sidecar(
    ts: TrackingSystem, freq: float, duration: float, software: str, synthetic: bool
) -> dict[str, Any]:
    """The ``_motion.json`` fields of one tracking system (after the task fields)."""
    counts = dict.fromkeys(MOTION_CHANNEL_TYPES, 0)
    for ch in ts.channels:
        counts[ch.type] = counts.get(ch.type, 0) + 1
    name = ts.name + (" (simulated twin: a synthetic participant)" if synthetic else "")
    return {
        "SamplingFrequency": freq,
        "SamplingFrequencyEffective": freq,
        "TrackingSystemName": name,
        "Manufacturer": ts.manufacturer,
        "ManufacturersModelName": ts.model,
        "SoftwareVersions": software,
        "RecordingDuration": round(duration, 6),
        "MotionChannelCount": len(ts.channels),
        **{f"{k}ChannelCount": v for k, v in sorted(counts.items())},
        "TrackedPointsCount": len({c.tracked_point for c in ts.channels} - {"n/a"}),
        "MissingValues": NA,
        "SubjectArtefactDescription": NA,
        "Description": _MOTION_ABOUT,
    }


@dataclass
class _RunExport:
    """One run being exported: its BIDS names, the task fields every sidecar repeats, its sample
    rows (tab-separated text), and the files written so far in the order the run lists them
    (each table before its sidecar)."""

    w: _Writer
    rf: RunFolder
    sub: str
    stem: str  # sub-<label>_ses-<label>_task-<label>
    tail: str  # acq-<label>_run-<index>
    task_info: dict[str, Any]
    header: list[str]
    rows: list[str]
    files: list[str] = field(default_factory=list)

    def name(self, folder: str, tracksys: str | None = None) -> str:
        """The path of the run's files in ``folder`` up to the suffix (``_beh``, ``_events``...)."""
        entity = "" if tracksys is None else f"_tracksys-{tracksys}"
        return f"{self.sub}/ses-{SESSION}/{folder}/{self.stem}{entity}_{self.tail}"

    def pair(self, base: str, sidecar: Mapping[str, Any], table: str) -> None:
        """``base.json`` (the task fields, then ``sidecar``) and ``base.tsv`` (``table``)."""
        self.w.json(f"{base}.json", {**self.task_info, **sidecar})
        self.w.text(f"{base}.tsv", table)
        self.files += [f"{base}.tsv", f"{base}.json"]

    def beh(self, run_info: Mapping[str, Any], freq: float) -> None:
        sidecar = {**run_info, "SamplingFrequency": freq, **sample_columns_dictionary(self.header)}
        table = "\n".join(["\t".join(self.header), *self.rows]) + "\n"
        self.pair(f"{self.name('beh')}_beh", sidecar, table)

    def events(self, folder: str, ev_rows: list[list[Any]]) -> None:
        table = _tsv_text(tuple(EVENTS_DICTIONARY), ev_rows)
        self.pair(f"{self.name(folder)}_events", EVENTS_DICTIONARY, table)

    def frame_log(self, log: FrameLogTables) -> None:
        """The display's frames and the input-to-photon latencies beside the samples."""
        frame_rows, latency_rows = _frame_rows(log)
        base = self.name("beh")
        about = {"Display": _display_name(self.rf), "Description": _FRAMES_ABOUT}
        frames = _tsv_text(tuple(FRAMES_DICTIONARY), frame_rows)
        self.pair(f"{base}_frames", {**about, **FRAMES_DICTIONARY}, frames)
        latency = _tsv_text(tuple(LATENCY_DICTIONARY), latency_rows)
        about = {"Description": _LATENCY_ABOUT}
        self.pair(f"{base}_inputlatency", {**about, **LATENCY_DICTIONARY}, latency)

    def motion(
        self, ts: TrackingSystem, cells: list[list[str]], sidecar: Mapping[str, Any]
    ) -> None:
        """One tracking system's ``_motion.tsv`` (its columns of the sample rows), ``_motion.json``
        and ``_channels.tsv``."""
        index = {c: i for i, c in enumerate(self.header)}
        cols = [index[ch.column] for ch in ts.channels]
        base = self.name("motion", ts.label)
        lines = ["\t".join([r[i] for i in cols]) for r in cells]
        self.w.text(f"{base}_motion.tsv", "\n".join(lines) + "\n")
        self.w.json(f"{base}_motion.json", {**self.task_info, **sidecar})
        channels = [[getattr(c, f) for f in _CHANNELS_HEADER] for c in ts.channels]
        self.w.tsv(f"{base}_channels.tsv", _CHANNELS_HEADER, channels)
        self.files += [f"{base}_motion.tsv", f"{base}_motion.json", f"{base}_channels.tsv"]


def _tracking_systems(header: Sequence[str]) -> list[TrackingSystem]:
    """The tracking systems whose every channel is a column of the run's samples."""
    have = set(header)
    return [ts for ts in TRACKING_SYSTEMS if all(ch.column in have for ch in ts.channels)]


def _export_run(
    w: _Writer, sub: str, step: Step, rf: RunFolder, run: int, synthetic: bool
) -> ExportedRun:
    """Write one run's files: the samples and events under ``beh/``, the frame log beside them
    when the run was shown on a display, and a ``motion/`` recording per tracking system (with
    the same events beside it, so the motion folder reads on its own)."""
    iface = str(rf.meta.get("interface") or step.interface)
    task = _course_label(rf, step)
    acq = _label(iface)
    header, rows = _sample_lines(rf)
    stem, tail = f"{sub}_ses-{SESSION}_task-{task}", f"acq-{acq}_run-{run}"
    ex = _RunExport(w, rf, sub, stem, tail, _task_info(step, iface, task), header, rows)
    run_info = _run_info(step, rf, iface, synthetic)
    freq = _sampling_frequency(rf)
    ex.beh(run_info, freq)
    ev_rows = _event_rows(rf)
    ex.events("beh", ev_rows)
    frame_log = rf.frame_log()
    if frame_log is not None:
        ex.frame_log(frame_log)
    systems = _tracking_systems(header)
    if systems:
        cells = [r.split("\t") for r in rows]
        duration = float(rf.t[-1] - rf.t[0]) if len(rf.t) else 0.0
        software = run_info["SoftwareVersions"]
        for n, ts in enumerate(systems):
            ex.motion(ts, cells, _motion_sidecar(ts, freq, duration, software, synthetic))
            if n == 0:
                ex.events("motion", ev_rows)
    return ExportedRun(sub, task, acq, run, step.kind, len(rows), tuple(ex.files))


def _event_rows(rf: RunFolder) -> list[list[Any]]:
    """``events.csv`` as BIDS events, sorted by onset (stable: events of one tick keep their
    logged order). The log is in tick order, but a gate crossing carries the interpolated
    crossing time, which can fall before an event logged earlier in the same tick."""
    rows = []
    for r in rf.events.itertuples(index=False):
        ints = [_int_or_na(getattr(r, c)) for c in ("agent", "gate", "star")]
        floats = [_float_or_na(getattr(r, c)) for c in ("x", "y", "z")]
        rows.append([float(r.t), 0, r.event, *ints, *floats])
    rows.sort(key=lambda row: row[0])
    return rows


def _int_or_na(v: Any) -> int | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return int(f) if math.isfinite(f) else None


def _float_or_na(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _questionnaire(p: Participant, step_id: str, problems: list[str]) -> dict[str, Any] | None:
    try:
        return p.completed_file(step_id)
    except (SwarmStudyError, OSError) as exc:
        problems.append(f"{p.id}: {step_id}: {exc}")
        return None


def _responses(
    p: Participant, step: str, cls: Any, problems: list[str]
) -> Iterator[tuple[str, Any]]:
    """Each interface's completed answers of questionnaire ``step`` (``tlx``, ``sus``), parsed
    by ``cls``; a record that is missing or does not parse is a problem and is left out."""
    for iface in INTERFACES:
        rec = _questionnaire(p, f"{iface}.{step}", problems)
        if rec is None:
            continue
        try:
            yield iface, cls.from_record(rec)
        except SwarmStudyError as exc:
            problems.append(f"{p.id}: {iface}.{step}: {exc}")


def _tlx_row(p: Participant, problems: list[str]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for iface, resp in _responses(p, "tlx", TLXResponse, problems):
        score = resp.score()
        for k in TLX_KEYS:
            row[f"{iface}_{k}"] = score.ratings[k]
            row[f"{iface}_{k}_weight"] = score.weights[k]
        canon = {frozenset(pair): pair for pair in TLX_PAIRS}
        for pos, (shown, choice) in enumerate(zip(resp.pairs_shown, resp.choices, strict=True)):
            a, b = canon[frozenset(shown)]
            key = f"{iface}_pair_{a}_{b}"
            row[f"{key}_choice"] = choice
            row[f"{key}_order"] = pos + 1
            row[f"{key}_left"] = shown[0]
        row[f"{iface}_weighted"] = score.weighted
        row[f"{iface}_raw"] = score.raw
    return row


def _sus_row(p: Participant, problems: list[str]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for iface, resp in _responses(p, "sus", SUSResponse, problems):
        for i, a in enumerate(resp.answers, start=1):
            row[f"{iface}_item{i:02d}"] = int(a)
        row[f"{iface}_sus"] = resp.score()
    return row


def _final_row(p: Participant, problems: list[str], comments: bool) -> dict[str, Any]:
    rec = _questionnaire(p, "final", problems)
    if rec is None:
        return {}
    try:
        resp = FinalResponse.from_record(rec)
    except SwarmStudyError as exc:
        problems.append(f"{p.id}: final: {exc}")
        return {}
    row: dict[str, Any] = {"preference": resp.preference, "more_sickness": resp.more_sickness}
    if comments:
        row["comments"] = resp.comments
    return row


def _participant_row(p: Participant, sub: str, problems: list[str]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "participant_id": sub,
        "species": "homo sapiens",
        "first_interface": p.condition_order[0],
        "synthetic": p.synthetic,
    }
    rec = _questionnaire(p, "demographics", problems)
    if rec is not None:
        age = rec.get("age")
        if isinstance(age, int) and not isinstance(age, bool):
            row["age"] = min(age, MAX_AGE)
        for c in DEMOGRAPHIC_CHOICES:
            v = rec.get(c.key)
            if isinstance(v, str) and v in c.options:
                row[c.key] = v
    return row


def _write_table(
    w: _Writer, rel: str, dictionary: Mapping[str, Any], rows: list[dict[str, Any]]
) -> None:
    header = [k for k in dictionary if k != "MeasurementToolMetadata"]
    w.json(rel[: -len(".tsv")] + ".json", dictionary)
    w.tsv(rel, header, ([r.get(c) for c in header] for r in rows))


def _readme(n: int, synthetic: bool) -> str:
    return (
        "# Body motion vs. RC transmitter control of a simulated drone swarm\n\n"
        f"{n} participants flew a simulated swarm of 15 drones through two courses with two "
        "interfaces (body motion: torso IMU, headset and hand controllers; an RC transmitter), "
        "in a counterbalanced within-subject design, seeing only the first-person view of a "
        "focal drone. After each interface block they filled the NASA-TLX and the SUS, and "
        "after both blocks the final questions.\n\n"
        + (
            "**Synthetic data**: some or all participants were generated by `swarm-study demo`; "
            "no person took part (see the `synthetic` column of participants.tsv).\n\n"
            if synthetic
            else ""
        )
        + "Layout: `participants.tsv` (demographics), `phenotype/` (questionnaires), and per "
        "participant `ses-01/beh/` (one `_beh.tsv` row per 100 Hz simulation tick: commands, "
        "swarm state and raw device values; `_events.tsv`: gates, stars, crashes...) and "
        "`ses-01/motion/` (the body signals of body runs, one file per tracking system). "
        "`task` is the course, `acq` the interface. Runs shown on a headset or the desktop "
        "mirror have the display's frame log beside them (`_frames.tsv`: one row per frame; "
        "`_inputlatency.tsv`: input-to-photon latency of each command change; listed in "
        "`.bidsignore`). Every column is described in the JSON "
        "sidecar next to its table: the sidecars are the data dictionary.\n\n"
        "Exported by `swarm-study export-bids` from the console's results root; the participant "
        "labels are pseudonymous and the key to them is not part of this dataset.\n"
    )


def _export_runs(
    w: _Writer, p: Participant, sub: str, kinds: set[str], problems: list[str]
) -> list[ExportedRun]:
    """The runs that completed ``p``'s run steps of ``kinds``, in protocol order; ``run``
    counts them per course and interface. A run that cannot be read is named in ``problems``
    and left out (its number is not used)."""
    out: list[ExportedRun] = []
    counter: dict[tuple[str, str], int] = {}
    for step in p.protocol.steps:
        if step.kind not in kinds:
            continue
        path = p.completed_run(step.id)
        if path is None:
            continue
        try:
            rf = read_run(path)
            if rf.torn:
                problems.append(
                    f"{p.id}: {step.id}: {' and '.join(rf.torn)} of {path.name} ended with a "
                    "torn line (the writer was killed); exported without that line"
                )
            key = (_course_label(rf, step), str(rf.meta.get("interface") or step.interface))
            run = counter.get(key, 0) + 1
            exported = _export_run(w, sub, step, rf, run, p.synthetic)
        except (SwarmStudyError, OSError) as exc:
            problems.append(f"{p.id}: {step.id}: not exported: {exc}")
            continue
        counter[key] = run
        out.append(exported)
    return out


def _dataset_description(people: Sequence[Participant]) -> dict[str, Any]:
    all_synthetic = bool(people) and all(p.synthetic for p in people)
    return {
        "Name": "Body motion vs. RC transmitter control of a simulated drone swarm"
        + (" (synthetic)" if all_synthetic else ""),
        "BIDSVersion": BIDS_VERSION,
        "DatasetType": "raw",
        "GeneratedBy": [
            {
                "Name": "swarm-study",
                "Version": str(software_info()["version"]),
                "Description": "swarm-study export-bids: the study console's results root as BIDS",
            }
        ],
    }


def _read_labels(path: Path) -> tuple[dict[str, str], int]:
    """The labels kept in ``path`` ({} when there is none yet) and the highest number ever
    given; BidsError naming the file and the key when the file is not what it should be."""
    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        return {}, 0
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BidsError(
            f"{path}: cannot be read ({exc}); it keeps the sub- labels, fix it"
        ) from exc
    if not isinstance(data, dict) or data.get("schema") != LABELS_SCHEMA:
        raise BidsError(f"{path}: schema: expected {LABELS_SCHEMA}")
    labels, top = data.get("labels"), data.get("highest")
    if not isinstance(labels, dict):
        raise BidsError(f"{path}: labels: expected an object of participant id -> sub- label")
    if isinstance(top, bool) or not isinstance(top, int) or top < 0:
        raise BidsError(f"{path}: highest: expected the highest number given, got {top!r}")
    seen: dict[int, str] = {}
    for pid, label in labels.items():
        try:
            validate_participant_id(pid)
        except RecordError as exc:
            raise BidsError(f"{path}: labels.{pid}: {exc}") from None
        m = _SUB_RE.fullmatch(label) if isinstance(label, str) else None
        if m is None:
            raise BidsError(f"{path}: labels.{pid}: expected sub-<digits>, got {label!r}")
        n = int(m.group(1))
        if n in seen:
            raise BidsError(f"{path}: labels.{pid}: {label} is {seen[n]}'s label too")
        seen[n] = pid
    return dict(labels), max([top, *seen])


def subject_labels(results: ResultsRoot) -> dict[str, str]:
    """The ``sub-`` label of every participant of the ledger (module docstring): the ones in
    the results root's label file, and for a participant without one the next number never
    given, in ledger order; the file is replaced atomically when labels were added."""
    path = results.root / LABELS_NAME
    labels, _ = _read_labels(path)
    if all(pid in labels for pid in results.participant_ids()):
        return labels  # nothing to add: the root is only read (it may be read-only)
    with results.locked():
        labels, top = _read_labels(path)  # again, under the lock: another export may have added
        new = [pid for pid in results.participant_ids() if pid not in labels]
        if new:
            for pid in new:
                top += 1
                labels[pid] = f"sub-{top:02d}"
            data = {
                "schema": LABELS_SCHEMA,
                "about": "The BIDS subject label of each participant (swarm-study export-bids): "
                "given once, kept across exports, never given again. The key to the "
                "pseudonyms: keep it out of any dataset you share.",
                "highest": top,
                "labels": labels,
            }
            try:
                atomic_write_json(path, data)
            except OSError as exc:
                raise BidsError(
                    f"{path}: cannot record the new sub- labels ({exc.strerror or exc})"
                ) from exc
            log.info("%s: labels given to %s", path, ", ".join(new))
    return labels


def check_out_path(root: Path | str, out: Path | str) -> None:
    """Refuse an output folder that is the results root or inside it (an export must never
    write among the participants' data)."""
    root_r, out_r = Path(root).resolve(), Path(out).resolve()
    if out_r == root_r or root_r in out_r.parents:
        raise BidsError(f"{out}: inside the results root {root}; choose an --out folder outside it")


def export_bids(
    root: Path | str,
    out: Path | str,
    *,
    include_practice: bool = False,
    include_comments: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> BidsExport:
    """Export the results root ``root`` as a BIDS dataset into the new (or empty) folder
    ``out``. Recorded runs always; ``include_practice`` adds the practice traversal and the free
    practice of each block. A participant or run that cannot be read is left out and named in
    :attr:`BidsExport.problems` (the rest is exported)."""
    out = Path(out)
    check_out_path(root, out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BidsError(f"{out} exists and is not an empty folder; choose a new --out folder")
    results = ResultsRoot(root)
    if not results.ledger_path.exists():
        raise BidsError(f"{results.ledger_path}: missing; {root} is not a results root")
    labels = subject_labels(results)
    problems: list[str] = []
    people: list[Participant] = []
    for entry in results.listing():
        # A withdrawn participant's data stay in the results root but leave every export.
        if getattr(entry, "withdrawal", None) is not None:
            log.info("%s: withdrawn; not exported", entry.pid)
            if entry.participant is not None:
                entry.participant.close()
            continue
        if entry.participant is None:
            problems.append(f"{entry.pid}: not exported: {entry.problem}")
            continue
        people.append(entry.participant)
    subjects = {p.id: labels[p.id] for p in people}
    kinds = {RECORDED_RUN} | ({PRACTICE_RUN, FREE_PRACTICE} if include_practice else set())
    result = BidsExport(out=out, subjects=subjects, problems=problems)
    try:
        with staged_dir(out, last=("dataset_description.json",)) as stage:
            w = _Writer(stage)
            part_rows, tlx_rows, sus_rows, final_rows = [], [], [], []
            for n, p in enumerate(people, start=1):
                sub = subjects[p.id]
                part_rows.append(_participant_row(p, sub, problems))
                ids = {"participant_id": sub, "session_id": f"ses-{SESSION}"}
                tlx_rows.append({**ids, **_tlx_row(p, problems)})
                sus_rows.append({**ids, **_sus_row(p, problems)})
                final_rows.append({**ids, **_final_row(p, problems, include_comments)})
                result.runs += _export_runs(w, p, sub, kinds, problems)
                if progress:
                    progress("participants", n, len(people))
            _write_table(w, "participants.tsv", participants_dictionary(), part_rows)
            _write_table(w, "phenotype/nasa_tlx.tsv", phenotype_dictionary("nasa_tlx"), tlx_rows)
            _write_table(w, "phenotype/sus.tsv", phenotype_dictionary("sus"), sus_rows)
            _write_table(
                w,
                "phenotype/final.tsv",
                phenotype_dictionary("final", include_comments),
                final_rows,
            )
            synthetic = any(p.synthetic for p in people)
            w.text(".bidsignore", BIDSIGNORE)
            w.text("README.md", _readme(len(people), synthetic))
            w.json("dataset_description.json", _dataset_description(people))
            result.files = sorted(w.files)
    finally:
        for p in people:
            p.close()  # read-only: no lock, but a closed participant refuses any use
    for problem in problems:
        log.warning("export-bids: %s", problem)
    return result


def check_key_path(out: Path | str, key: Path | str) -> None:
    """Refuse a key file inside the dataset (it would undo the pseudonymisation) or one that
    exists (a key is never overwritten); call it before exporting."""
    out_r, key_r = Path(out).resolve(), Path(key).resolve()
    if key_r == out_r or out_r in key_r.parents:
        raise BidsError(f"{key}: the key must not be written inside the dataset {out}")
    if key_r.exists():
        raise BidsError(f"{key} exists; a key is never overwritten")


def write_key(export: BidsExport, path: Path | str) -> Path:
    """Write the key from the original participant ids to the ``sub`` labels (CSV) to ``path``,
    which must be outside the exported dataset (the key would undo the pseudonymisation)."""
    path = Path(path)
    check_key_path(export.out, path)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["participant", "participant_id"])
    for pid, sub in export.subjects.items():
        wr.writerow([pid, sub])
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "x", encoding="utf-8", newline="") as f:
        f.write(buf.getvalue())
    return path
