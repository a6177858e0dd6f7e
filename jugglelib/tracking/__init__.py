"""Motion capture of the two balls: NatNet (OptiTrack Motive's protocol), ball tracks, the reward from tracks,
and the NatNet twin. The protocol as implemented, and the Motive settings a session needs: ``docs/natnet.md``.

==========================================  ===========================================================
:mod:`jugglelib.tracking.wire`              header, version rule (3.0+; 4.1 frames, 4.2 descriptions), reader
:mod:`jugglelib.tracking.natnet`            frames of data: parser and encoder
:mod:`jugglelib.tracking.modeldef`          data descriptions (model definitions): parser and encoder
:mod:`jugglelib.tracking.messages`          the command channel's messages
:mod:`jugglelib.tracking.client`            NatNet client: connect, version, unicast/multicast, faults
:mod:`jugglelib.tracking.server`            NatNet server (the twin's command channel and frames)
:mod:`jugglelib.tracking.receiver`          bare UDP frame receiver (unicast or multicast)
:mod:`jugglelib.tracking.balls`             balls by name, marker-to-ball gating, ball 2's release
:mod:`jugglelib.tracking.tracked_reward`    occlusion-aware juggling duration with its evidence
:mod:`jugglelib.tracking.twin`              a rollout's balls as Motive's frames and model definitions
:mod:`jugglelib.tracking.live`              the running robot twin streamed; a rollout's balls read
==========================================  ===========================================================

Nothing here imports MuJoCo; the 0.6 m rule comes from :mod:`jugglelib.reward`.
"""

from jugglelib.tracking.balls import (
    BallModel,
    BallModelError,
    BallTracks,
    Release,
    TrackerSettings,
    TrackingError,
    detect_release,
    frame_markers,
    track_balls,
    tracks_from_frames,
    tracks_from_named_frames,
)
from jugglelib.tracking.client import NatNetClient, NatNetTimeout
from jugglelib.tracking.live import LiveTwin, RolloutBalls
from jugglelib.tracking.modeldef import ModelDefinitions, encode_model_definitions, parse_model_definitions
from jugglelib.tracking.natnet import Frame, NatNetError, encode_frame, parse_frame
from jugglelib.tracking.receiver import NatNetReceiver
from jugglelib.tracking.server import NatNetServer, Player
from jugglelib.tracking.tracked_reward import Gap, RewardReport, juggling_reward
from jugglelib.tracking.twin import Dropouts, NatNetTwin, TwinError, funnel_occlusion
from jugglelib.tracking.wire import NatNetVersionWarning

__all__ = [
    "BallModel",
    "BallModelError",
    "BallTracks",
    "LiveTwin",
    "ModelDefinitions",
    "NatNetClient",
    "NatNetServer",
    "NatNetTimeout",
    "NatNetVersionWarning",
    "Player",
    "RolloutBalls",
    "encode_model_definitions",
    "parse_model_definitions",
    "tracks_from_named_frames",
    "Dropouts",
    "Frame",
    "Gap",
    "NatNetError",
    "NatNetReceiver",
    "NatNetTwin",
    "Release",
    "RewardReport",
    "TrackerSettings",
    "TrackingError",
    "TwinError",
    "detect_release",
    "encode_frame",
    "frame_markers",
    "funnel_occlusion",
    "juggling_reward",
    "parse_frame",
    "track_balls",
    "tracks_from_frames",
]
