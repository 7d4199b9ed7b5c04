# par4 tune, 2026-12-22: spd gains searched offline on the calibrated twin (cases 1-3 and noise);
# an overlay on config/par4.yaml: `par4 launch --params-overlay THIS`.
# spd kpx7.4 kdx4.29 betax1.23 (factors on config/par4.yaml's gains): worst spectral radius 0.9459 (<= 0.95), eq. 25 0.9894, payloads 0, 2 kg
# 40 s runs, worst tracking RMSE / paper 0.156; per case (deg): case 1 0.0332 0.0328 0.0288 0.0364; case 2 0.0480 0.0471 0.0391 0.0497; case 3 0.0378 0.0385 0.0334 0.0409; case 4 0.0334 0.0330 0.0291 0.0366
controller:
  ros__parameters:
    kp: [4832.75, 4832.75, 4700.95, 3514.73]
    kd: [25.469, 25.469, 22.9221, 12.7345]
    beta: [0.184986, 0.184986, 0.184986, 0.184986]
