"""Particles: segmentation of the reference frame, soft/rigid classification, rigid motion per frame, and
per-particle masked ROIs read by windows from huge frames (DESIGN.md, layer 3; imports ``dic`` only).

Typical use::

    from tracking import frame_list, segment, track, extract_rois
    frames = frame_list("run42/")                  # natural sort
    particles = segment(frames[0])                 # ParticleTable
    tracks = track(frames, particles)              # Tracks: translation, rotation, status per frame
    rois = extract_rois(frames[5], particles, [tracks.motion(5, i) for i in range(len(particles))],
                        correct="rigid")
"""

from dic.frames import FrameReader, frame_list, natural_key, open_frame, write_tiled_tiff
from tracking.motion import ParticleMotion, polar_angle, rotation_matrix
from tracking.roi import ParticleROI, dic_points, extract_roi, extract_rois
from tracking.segment import KindRule, Particle, ParticleTable, classify, segment
from tracking.track import Tracks, TrackSettings, TrackStatus, track

__all__ = [
    "FrameReader",
    "open_frame",
    "frame_list",
    "natural_key",
    "write_tiled_tiff",
    "ParticleMotion",
    "polar_angle",
    "rotation_matrix",
    "ParticleROI",
    "dic_points",
    "extract_roi",
    "extract_rois",
    "KindRule",
    "Particle",
    "ParticleTable",
    "classify",
    "segment",
    "Tracks",
    "TrackSettings",
    "TrackStatus",
    "track",
]
