# SOIC-8, JEDEC MS-012 variation AA (150 mil body), 1.27 mm pitch.
family: soic-8
description: SOIC-8 gull-wing, JEDEC MS-012 AA
version: 1
silhouette:            # the backlight footprint: lead tips to lead tips x body length
  length_mm: 6.00
  width_mm: 4.90
  tolerance_mm: 0.40
segmentation:
  lights: {backlight: 100}
  threshold: isodata   # Ridler-Calvard
  polarity: dark
  min_area_mm2: 1.0
  max_area_mm2: 200
  margin_mm: 0.6
autofocus:
  lights: {leds: [100, 100, 100]}   # the paper: all layers on
  measure: sobel_variance
  coarse_step_mm: 0.8
  fine_step_mm: 0.2
  max_acquisitions: 40
illumination:
  candidates: {on_off: all}
  w: 100
  region: leads
inspection:
  leads:
    layout: dual
    count: 8
    per_side: 4
    pitch_mm: {min: 1.22, nom: 1.27, max: 1.32}
    width_mm: {min: 0.31, nom: 0.41, max: 0.51}
    length_mm: {min: 0.85, nom: 1.05, max: 1.25}   # body edge to lead tip, seen from above
    max_offset_mm: 0.10
  body:
    length_mm: {min: 4.80, nom: 4.90, max: 5.00}
    width_mm: {min: 3.80, nom: 3.90, max: 4.00}
