# The simulator's part library: materials and package families, in mm.
#
# Families are data: a new package of a known kind (gull-wing-dual, two-terminal-chip,
# can-on-base) is a new entry here (or under `families:` in a scene file), not code.
# Dimensions are the nominal package dimensions the recipes use.
#
# Materials: reflection coefficients of eq. 10 of Roh et al. 2002 (k_diff = K_diff,
# k_spec = K_spec, k_g = k_g). Radiance is in DN for sensor gain 1 (see docs/simulator.md).

materials:
  epoxy:        # black mould compound: dark, slightly glossy
    k_diff: 0.8
    k_spec: 1.0
    k_g: 6.0
  tin:          # tin-plated leads and terminations: bright specular
    k_diff: 3.0
    k_spec: 130.0
    k_g: 18.0
  ceramic:      # chip body: light, matte
    k_diff: 3.0
    k_spec: 4.0
    k_g: 4.0
  aluminium:    # electrolytic capacitor can: brushed, specular
    k_diff: 4.0
    k_spec: 80.0
    k_g: 9.0
  solder-mask:  # green solder mask seen in grey: dark, glossy
    k_diff: 2.5
    k_spec: 6.0
    k_g: 6.0
  overglaze:    # a thick-film resistor's top coat: dark, matte, unmarked (a plain top)
    k_diff: 1.5
    k_spec: 0.5
    k_g: 4.0
  stage:        # the translucent backlit stage plate seen from above: matte grey
    k_diff: 0.8
    k_spec: 0.0
    k_g: 1.0
  paper-hemisphere:  # the coefficients of the paper's Fig. 4-5 simulation
    k_diff: 21.8
    k_spec: 214.0
    k_g: 1.25

families:
  soic-8:
    kind: gull-wing-dual
    description: "SOIC-8, JEDEC MS-012 AA"
    body: {length_mm: 4.90, width_mm: 3.90, height_mm: 1.50, standoff_mm: 0.10,
           bevel_mm: 0.12, material: epoxy}
    leads: {per_side: 4, pitch_mm: 1.27, width_mm: 0.41, span_mm: 6.00,
            thickness_mm: 0.20, shoulder_height_mm: 0.75, shoulder_mm: 0.20,
            bend_mm: 0.35, material: tin}
    focus: leads

  soic-14:
    kind: gull-wing-dual
    description: "SOIC-14, JEDEC MS-012 AB"
    body: {length_mm: 8.65, width_mm: 3.90, height_mm: 1.50, standoff_mm: 0.10,
           bevel_mm: 0.12, material: epoxy}
    leads: {per_side: 7, pitch_mm: 1.27, width_mm: 0.41, span_mm: 6.00,
            thickness_mm: 0.20, shoulder_height_mm: 0.75, shoulder_mm: 0.20,
            bend_mm: 0.35, material: tin}
    focus: leads

  chip-1206:
    kind: two-terminal-chip
    description: "rectangular chip 1206 (3216 metric)"
    body: {length_mm: 3.20, width_mm: 1.60, height_mm: 0.55, edge_radius_mm: 0.08,
           material: ceramic}
    terminals: {length_mm: 0.50, material: tin}
    focus: top

  alcap-6.3:
    kind: can-on-base
    description: "aluminium electrolytic capacitor, SMD, case 6.3 x 5.4"
    base: {size_mm: 6.60, height_mm: 1.00, chamfer_mm: 1.00,
           chamfered_corners: ["-+", "--"], material: epoxy}
    can: {diameter_mm: 6.30, top_mm: 5.40, edge_radius_mm: 0.50, vent_width_mm: 0.20,
          vent_depth_mm: 0.10, material: aluminium}
    terminals: {width_mm: 0.65, protrusion_mm: 1.00, thickness_mm: 0.15, material: tin}
    focus: top

  chip-2512:
    kind: two-terminal-chip
    description: "thick-film chip resistor 2512 (6332 metric), plain overglaze top"
    body: {length_mm: 6.30, width_mm: 3.20, height_mm: 0.55, edge_radius_mm: 0.08,
           material: overglaze}
    terminals: {length_mm: 0.60, material: tin}
    focus: top
