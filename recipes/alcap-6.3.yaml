# Aluminium electrolytic capacitor, SMD case 6.3 x 5.4: can on a square plastic base,
# two terminals protruding on opposite sides.
family: alcap-6.3
description: Aluminium electrolytic capacitor, SMD, case 6.3 x 5.4
version: 1
silhouette:            # terminal tip to terminal tip x base
  length_mm: 8.60
  width_mm: 6.60
  tolerance_mm: 0.50
segmentation:
  lights: {backlight: 100}
  threshold: isodata
  polarity: dark
  min_area_mm2: 1.0
  max_area_mm2: 200
  margin_mm: 0.6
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
  leads:               # the two terminals are the leads
    layout: two-terminal
    count: 2
    per_side: 1
    width_mm: {min: 0.50, nom: 0.65, max: 0.80}
    length_mm: {min: 0.70, nom: 1.00, max: 1.30}
    max_offset_mm: 0.20
  body:
    length_mm: {min: 6.40, nom: 6.60, max: 6.80}
    width_mm: {min: 6.40, nom: 6.60, max: 6.80}
