"""The demonstration file layout (HDF5, robomimic-like). Keys are constants here, used everywhere.

    /data                                 attrs: format_version, robot, task, level, episodes (JSON list
                                          of the episode indices written), header_sha256 (of the others)
    /data/demo_<i>                        attrs: task, variation, level, seed, instruction, success,
                                          segments (JSON {entity: [geom ids]}: "obj/item",
                                          "container/bin", "cabinet/c", "button/b", "table", "robot"),
                                          sha256 (of the episode's name, datasets and attributes)
    /data/demo_<i>/keyframes/<k>/obs/q, dq, gripper          arm joints [rad], [rad/s]; width [m]
    /data/demo_<i>/keyframes/<k>/obs/cameras/<name>/rgb       (H, W, 3) uint8
                                               .../depth      (H, W) float32 [m]
                                               .../segmentation (H, W) int32 MuJoCo geom id, -1 background
                                               .../K          (3, 3) intrinsics [px]
                                               .../T_world_cam (4, 4) OpenCV camera pose
    /data/demo_<i>/keyframes/<k>/intent   attrs: primitive, step_text, memory (JSON list of done steps),
                                          referred (the entity the step names, "" for a retract)
                                          datasets: T_world_tcp (4, 4), gripper_width (NaN: keep),
                                          approach (3,), direction (3,), distance, roi (2, 3)
    /data/demo_<i>/proprio/t, q, dq, gripper                  the trajectory at PROPRIO_HZ (dense tracks):
                           .../T_world_tcp (T, 4, 4)             the TCP pose at the measured joints
                           .../keyframe (T,) int32               the key frame whose intent is active (−1: none)
                           .../waypoint (T,) int16               index into the group's ``waypoints`` attr
                                                                 (JSON list of waypoint labels; −1: none)
    /data/demo_<i>/wrist/t (M,), sample (M,) int32               the wrist camera at WRIST_HZ during the approach
                                                                 segments (sample: the proprio index then)
                         .../rgb (M, h, w, 3) uint8, depth (M, h, w) float32 [m], K (3, 3), T_world_cam (M, 4, 4)

An episode is written under a temporary name and renamed once complete, so a file never holds
half an episode under a ``demo_`` name. The checksums (:mod:`clapmpc.data.checksum`) make a damaged
file an error instead of other data; files of format 3 written before them (no ``header_sha256``)
are still read, their episodes unchecked.

Format 3 added the dense tracks (TCP pose, active key frame and waypoint per sample) and the
wrist camera; files of format 2 are refused (collect them again: ``clapmpc collect``).
"""

FORMAT_VERSION = 3
DATA = "data"
DEMO_PREFIX = "demo_"
TMP_PREFIX = "_partial_demo_"
KEYFRAMES = "keyframes"
OBS = "obs"
CAMERAS = "cameras"
INTENT = "intent"
PROPRIO = "proprio"
PROPRIO_HZ = 50
CAMERA_KEYS = ("rgb", "depth", "segmentation", "K", "T_world_cam")
PROPRIO_KEYS = ("q", "dq", "gripper")
DENSE_KEYS = ("T_world_tcp", "keyframe", "waypoint")
WAYPOINTS_ATTR = "waypoints"
WRIST = "wrist"
WRIST_HZ = 10
WRIST_KEYS = ("t", "sample", "rgb", "depth", "K", "T_world_cam")
CHECKSUM_ATTR = "sha256"
HEADER_DIGEST_ATTR = "header_sha256"
EPISODES_ATTR = "episodes"
INTENT_ARRAYS = ("T_world_tcp", "gripper_width", "approach", "direction", "distance", "roi")
