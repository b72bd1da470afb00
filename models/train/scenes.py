"""Scenario files for `sitecap simulate` written by the training scripts: a fixed camera's
scenario header and the TOML lines of an entity (docs/scenarios.md has every key)."""


def fixed_camera_header(name, description, duration, fps, size, ents, camera):
    """`[scenario]`, `[ground]` (the entities' extent plus 5 m), `[camera]` and `[effects]`
    (clean images) for a fixed camera at the origin. camera = (kind, hfov, height, yaw, tilt)."""
    kind, hfov, h, yaw, tilt = camera
    xs = [0.0] + [p[0] for e in ents for p in e["path_m"]]
    ys = [0.0] + [p[1] for e in ents for p in e["path_m"]]
    return f"""[scenario]
name = "{name}"
description = "{description}"
duration_s = {duration}
fps = {fps}
width = {size[0]}
height = {size[1]}

[ground]
extent_m = [{min(xs) - 5:.2f}, {min(ys) - 5:.2f}, {max(xs) + 5:.2f}, {max(ys) + 5:.2f}]
texture = "gravel"

[camera]
name = "cam1"
kind = "{kind}"
hfov_deg = {hfov:.3f}
position_m = [0.0, 0.0, {h:.3f}]
yaw_deg = {yaw:.3f}
tilt_deg = {tilt:.3f}

[effects]
blur_sigma = 0.0
noise_sigma = 0.0
illumination = 0.0
occlusion = 0.0
jpeg_quality = 50
"""


def entity_lines(e):
    """One `[[entities]]` table: paths and arm tables inline, floats to 3 decimals."""
    out = ["[[entities]]"]
    for k, v in e.items():
        if k == "path_m":
            out.append("path_m = [" + ", ".join(f"[{x:.3f}, {y:.3f}]" for x, y in v) + "]")
        elif k == "arm":
            out.append("arm = { " + ", ".join(
                f"{ak} = [{av[0]:.3f}, {av[1]:.3f}]" if isinstance(av, list) else f"{ak} = {av:.3f}"
                for ak, av in v.items()) + " }")
        elif isinstance(v, str):
            out.append(f'{k} = "{v}"')
        elif isinstance(v, float):
            out.append(f"{k} = {v:.3f}")
        else:
            out.append(f"{k} = {v}")
    out.append("")
    return out
