%YAML 1.2
---
image_width: 320
image_height: 240
K1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 277.12812921102039, 0., 159.5, 0., 277.12812921102039, 119.5,
       0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
K2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 277.12812921102039, 0., 159.5, 0., 277.12812921102039, 119.5,
       0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 0.99999999999999989, -1.2591542498121554e-18,
       8.9448131588637274e-19, -1.2591542498121554e-18, 1.,
       3.6071396148981068e-17, 8.9448131588637274e-19,
       3.6071396148981068e-17, 1.0000000000000002 ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -0.10000000000000001, 0., 0. ]
