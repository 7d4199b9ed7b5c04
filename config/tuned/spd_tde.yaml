# par4 tune, 2026-12-22: spd_tde gains searched offline on the calibrated twin (cases 1-3);
# an overlay on config/par4.yaml: `par4 launch --params-overlay THIS`.
# spd_tde m_barx11.5 kd_starx0.6 kp_starx0.74 betax1.23 (factors on config/par4.yaml's gains): worst spectral radius 0.9489 (<= 0.95), eq. 25 0.8782 (<= 0.95), payloads 0, 2 kg
# 40 s runs, worst tracking RMSE / paper 0.092; per case (deg): case 1 0.0017 0.0012 0.0020 0.0021; case 2 0.0025 0.0015 0.0022 0.0026; case 3 0.0017 0.0013 0.0021 0.0021
controller:
  ros__parameters:
    m_bar: [0.0819375, 0.0819375, 0.0819375, 0.0819375]
    kd_star: [240.0, 240.0, 237.0, 234.0]
    kp_star: [3107.76, 3107.76, 3070.76, 3033.77]
    beta: [0.184986, 0.184986, 0.184986, 0.184986]
