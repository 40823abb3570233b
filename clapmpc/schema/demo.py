"""The demonstration file layout (HDF5, robomimic-like). Keys are constants here, used everywhere.

    /data                                 attrs: format_version, robot
    /data/demo_<i>                        attrs: task, variation, level, seed, instruction, success,
                                          segments (JSON {entity: [geom ids]}: "obj/item",
                                          "container/bin", "cabinet/c", "button/b", "table", "robot")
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
    /data/demo_<i>/proprio/t, q, dq, gripper                  the trajectory at PROPRIO_HZ

An episode is written under a temporary name and renamed once complete, so a file never holds
half an episode under a ``demo_`` name.
"""

FORMAT_VERSION = 2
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
INTENT_ARRAYS = ("T_world_tcp", "gripper_width", "approach", "direction", "distance", "roi")
