# Rectangular chip 1206 (3216 metric): two metallised terminations, one at each end.
family: chip-1206
description: Chip resistor/capacitor 1206 (3216 metric)
version: 1
silhouette:
  length_mm: 3.20
  width_mm: 1.60
  tolerance_mm: 0.30
segmentation:
  lights: {backlight: 100}
  threshold: isodata
  polarity: dark
  min_area_mm2: 1.0
  max_area_mm2: 200
  margin_mm: 0.5
autofocus:
  lights: {leds: [100, 100, 100]}
  measure: sobel_variance
  coarse_step_mm: 0.8
  fine_step_mm: 0.2
  max_acquisitions: 40
illumination:
  candidates: {on_off: all}
  w: 100
  region: leads
inspection:
  leads:               # the two terminations are the leads
    layout: two-terminal
    count: 2
    per_side: 1
    # seen from above: the rounded edges of a termination reflect away from the camera,
    # so its bright width reads up to ~0.2 mm under the body width
    width_mm: {min: 1.35, nom: 1.60, max: 1.75}
    length_mm: {min: 0.25, nom: 0.50, max: 0.75}
    max_offset_mm: 0.15
  body:
    length_mm: {min: 3.00, nom: 3.20, max: 3.40}
    # seen from above: the rounded edges of a termination reflect away from the camera,
    # so its bright width reads up to ~0.2 mm under the body width
    width_mm: {min: 1.35, nom: 1.60, max: 1.75}
