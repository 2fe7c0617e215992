description: "Paper Table 5: surround vs tiled viewpoints"
parameters:
  project.trajectory: [surround, tiled]
