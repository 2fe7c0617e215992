description: "Paper Table 3: number of views V on the surround trajectory"
parameters:
  project.num_views: [50, 100, 150, 200]
