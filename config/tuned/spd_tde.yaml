# par4 tune, 2026-12-22: spd_tde gains searched offline on the calibrated twin (cases 1-3 and noise);
# an overlay on config/par4.yaml: `par4 launch --params-overlay THIS`.
# spd_tde m_barx10 kd_starx0.5 kp_starx0.5 betax0.87 (factors on config/par4.yaml's gains): worst spectral radius 0.9487 (<= 0.95), eq. 25 0.8941 (<= 0.95), payloads 0, 2 kg
# 40 s runs, worst tracking RMSE / paper 0.173; per case (deg): case 1 0.0012 0.0012 0.0013 0.0013; case 2 0.0018 0.0019 0.0018 0.0018; case 3 0.0015 0.0015 0.0016 0.0014; case 4 0.0036 0.0036 0.0036 0.0036
controller:
  ros__parameters:
    m_bar: [0.07125, 0.07125, 0.07125, 0.07125]
    kd_star: [200.0, 200.0, 197.5, 195.0]
    kp_star: [2100.0, 2100.0, 2075.0, 2050.0]
    beta: [0.130435, 0.130435, 0.130435, 0.130435]
