description: "Paper Table 4: elevation and azimuth step of the surround trajectory (paired values)"
mode: zip
parameters:
  project.elevation_step_deg: [0.1, 0.3, 0.5, 0.7, 0.9]
  project.azimuth_step_deg: [5.5, 6.5, 7.5, 8.5, 9.5]
