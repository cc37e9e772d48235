# A swarm of 200 vehicles in 20 target groups of 10 (written by
# scripts/make_swarm_scenario.py; regenerate rather than edit). Targets on a 5 x 4 grid
# 2000 m apart, every other row moving east at 5 m/s (the same velocity: the
# grid keeps its spacing); every vehicle starts on its group's 300 m circle at its spaced
# phase (360 / 10 degrees), heading along the guidance field: the run checks holding at
# scale, not acquiring. Phase keeping runs within each group; there are no obstacles.
name: swarm-200
duration_s: 120
dt_s: 0.025
guidance_period_s: 0.05   # a 20 Hz companion loop
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
wind_m_s: [0, 0]
guidance:
  preset: phase-pi
  standoff_radius_m: 300
  phase_spacing_deg: auto
output:
  sample_period_s: 1.0

vehicles:
  - {name: g00u0, start: {x_m: -3700.0, y_m: -3000.0, heading: field}, altitude_m: 100}
  - {name: g00u1, start: {x_m: -3757.3, y_m: -2823.7, heading: field}, altitude_m: 110}
  - {name: g00u2, start: {x_m: -3907.3, y_m: -2714.7, heading: field}, altitude_m: 120}
  - {name: g00u3, start: {x_m: -4092.7, y_m: -2714.7, heading: field}, altitude_m: 100}
  - {name: g00u4, start: {x_m: -4242.7, y_m: -2823.7, heading: field}, altitude_m: 110}
  - {name: g00u5, start: {x_m: -4300.0, y_m: -3000.0, heading: field}, altitude_m: 120}
  - {name: g00u6, start: {x_m: -4242.7, y_m: -3176.3, heading: field}, altitude_m: 100}
  - {name: g00u7, start: {x_m: -4092.7, y_m: -3285.3, heading: field}, altitude_m: 110}
  - {name: g00u8, start: {x_m: -3907.3, y_m: -3285.3, heading: field}, altitude_m: 120}
  - {name: g00u9, start: {x_m: -3757.3, y_m: -3176.3, heading: field}, altitude_m: 100}
  - {name: g01u0, start: {x_m: -1702.2, y_m: -2963.4, heading: field}, altitude_m: 100}
  - {name: g01u1, start: {x_m: -1780.6, y_m: -2795.4, heading: field}, altitude_m: 110}
  - {name: g01u2, start: {x_m: -1942.8, y_m: -2705.5, heading: field}, altitude_m: 120}
  - {name: g01u3, start: {x_m: -2126.8, y_m: -2728.1, heading: field}, altitude_m: 100}
  - {name: g01u4, start: {x_m: -2262.4, y_m: -2854.6, heading: field}, altitude_m: 110}
  - {name: g01u5, start: {x_m: -2297.8, y_m: -3036.6, heading: field}, altitude_m: 120}
  - {name: g01u6, start: {x_m: -2219.4, y_m: -3204.6, heading: field}, altitude_m: 100}
  - {name: g01u7, start: {x_m: -2057.2, y_m: -3294.5, heading: field}, altitude_m: 110}
  - {name: g01u8, start: {x_m: -1873.2, y_m: -3271.9, heading: field}, altitude_m: 120}
  - {name: g01u9, start: {x_m: -1737.6, y_m: -3145.4, heading: field}, altitude_m: 100}
  - {name: g02u0, start: {x_m: 291.1, y_m: -2927.4, heading: field}, altitude_m: 100}
  - {name: g02u1, start: {x_m: 192.8, y_m: -2770.2, heading: field}, altitude_m: 110}
  - {name: g02u2, start: {x_m: 20.9, y_m: -2700.7, heading: field}, altitude_m: 120}
  - {name: g02u3, start: {x_m: -159.0, y_m: -2745.6, heading: field}, altitude_m: 100}
  - {name: g02u4, start: {x_m: -278.2, y_m: -2887.6, heading: field}, altitude_m: 110}
  - {name: g02u5, start: {x_m: -291.1, y_m: -3072.6, heading: field}, altitude_m: 120}
  - {name: g02u6, start: {x_m: -192.8, y_m: -3229.8, heading: field}, altitude_m: 100}
  - {name: g02u7, start: {x_m: -20.9, y_m: -3299.3, heading: field}, altitude_m: 110}
  - {name: g02u8, start: {x_m: 159.0, y_m: -3254.4, heading: field}, altitude_m: 120}
  - {name: g02u9, start: {x_m: 278.2, y_m: -3112.4, heading: field}, altitude_m: 100}
  - {name: g03u0, start: {x_m: 2280.1, y_m: -2892.5, heading: field}, altitude_m: 100}
  - {name: g03u1, start: {x_m: 2163.4, y_m: -2748.4, heading: field}, altitude_m: 110}
  - {name: g03u2, start: {x_m: 1984.3, y_m: -2700.4, heading: field}, altitude_m: 120}
  - {name: g03u3, start: {x_m: 1811.2, y_m: -2766.9, heading: field}, altitude_m: 100}
  - {name: g03u4, start: {x_m: 1710.2, y_m: -2922.4, heading: field}, altitude_m: 110}
  - {name: g03u5, start: {x_m: 1719.9, y_m: -3107.5, heading: field}, altitude_m: 120}
  - {name: g03u6, start: {x_m: 1836.6, y_m: -3251.6, heading: field}, altitude_m: 100}
  - {name: g03u7, start: {x_m: 2015.7, y_m: -3299.6, heading: field}, altitude_m: 110}
  - {name: g03u8, start: {x_m: 2188.8, y_m: -3233.1, heading: field}, altitude_m: 120}
  - {name: g03u9, start: {x_m: 2289.8, y_m: -3077.6, heading: field}, altitude_m: 100}
  - {name: g04u0, start: {x_m: 4264.9, y_m: -2859.2, heading: field}, altitude_m: 100}
  - {name: g04u1, start: {x_m: 4131.5, y_m: -2730.4, heading: field}, altitude_m: 110}
  - {name: g04u2, start: {x_m: 3947.9, y_m: -2704.6, heading: field}, altitude_m: 120}
  - {name: g04u3, start: {x_m: 3784.2, y_m: -2791.6, heading: field}, altitude_m: 100}
  - {name: g04u4, start: {x_m: 3702.9, y_m: -2958.2, heading: field}, altitude_m: 110}
  - {name: g04u5, start: {x_m: 3735.1, y_m: -3140.8, heading: field}, altitude_m: 120}
  - {name: g04u6, start: {x_m: 3868.5, y_m: -3269.6, heading: field}, altitude_m: 100}
  - {name: g04u7, start: {x_m: 4052.1, y_m: -3295.4, heading: field}, altitude_m: 110}
  - {name: g04u8, start: {x_m: 4215.8, y_m: -3208.4, heading: field}, altitude_m: 120}
  - {name: g04u9, start: {x_m: 4297.1, y_m: -3041.8, heading: field}, altitude_m: 100}
  - {name: g05u0, start: {x_m: -3754.3, y_m: -827.9, heading: field}, altitude_m: 100}
  - {name: g05u1, start: {x_m: -3902.3, y_m: -716.3, heading: field}, altitude_m: 110}
  - {name: g05u2, start: {x_m: -4087.7, y_m: -713.1, heading: field}, altitude_m: 120}
  - {name: g05u3, start: {x_m: -4239.6, y_m: -819.5, heading: field}, altitude_m: 100}
  - {name: g05u4, start: {x_m: -4300.0, y_m: -994.8, heading: field}, altitude_m: 110}
  - {name: g05u5, start: {x_m: -4245.7, y_m: -1172.1, heading: field}, altitude_m: 120}
  - {name: g05u6, start: {x_m: -4097.7, y_m: -1283.7, heading: field}, altitude_m: 100}
  - {name: g05u7, start: {x_m: -3912.3, y_m: -1286.9, heading: field}, altitude_m: 110}
  - {name: g05u8, start: {x_m: -3760.4, y_m: -1180.5, heading: field}, altitude_m: 120}
  - {name: g05u9, start: {x_m: -3700.0, y_m: -1005.2, heading: field}, altitude_m: 100}
  - {name: g06u0, start: {x_m: -1777.1, y_m: -799.3, heading: field}, altitude_m: 100}
  - {name: g06u1, start: {x_m: -1937.6, y_m: -706.6, heading: field}, altitude_m: 110}
  - {name: g06u2, start: {x_m: -2122.0, y_m: -725.9, heading: field}, altitude_m: 120}
  - {name: g06u3, start: {x_m: -2259.8, y_m: -850.0, heading: field}, altitude_m: 100}
  - {name: g06u4, start: {x_m: -2298.4, y_m: -1031.4, heading: field}, altitude_m: 110}
  - {name: g06u5, start: {x_m: -2222.9, y_m: -1200.7, heading: field}, altitude_m: 120}
  - {name: g06u6, start: {x_m: -2062.4, y_m: -1293.4, heading: field}, altitude_m: 100}
  - {name: g06u7, start: {x_m: -1878.0, y_m: -1274.1, heading: field}, altitude_m: 110}
  - {name: g06u8, start: {x_m: -1740.2, y_m: -1150.0, heading: field}, altitude_m: 120}
  - {name: g06u9, start: {x_m: -1701.6, y_m: -968.6, heading: field}, altitude_m: 100}
  - {name: g07u0, start: {x_m: 196.8, y_m: -773.6, heading: field}, altitude_m: 100}
  - {name: g07u1, start: {x_m: 26.1, y_m: -701.1, heading: field}, altitude_m: 110}
  - {name: g07u2, start: {x_m: -154.5, y_m: -742.8, heading: field}, altitude_m: 120}
  - {name: g07u3, start: {x_m: -276.2, y_m: -882.8, heading: field}, altitude_m: 100}
  - {name: g07u4, start: {x_m: -292.3, y_m: -1067.5, heading: field}, altitude_m: 110}
  - {name: g07u5, start: {x_m: -196.8, y_m: -1226.4, heading: field}, altitude_m: 120}
  - {name: g07u6, start: {x_m: -26.1, y_m: -1298.9, heading: field}, altitude_m: 100}
  - {name: g07u7, start: {x_m: 154.5, y_m: -1257.2, heading: field}, altitude_m: 110}
  - {name: g07u8, start: {x_m: 276.2, y_m: -1117.2, heading: field}, altitude_m: 120}
  - {name: g07u9, start: {x_m: 292.3, y_m: -932.5, heading: field}, altitude_m: 100}
  - {name: g08u0, start: {x_m: 2167.8, y_m: -751.3, heading: field}, altitude_m: 100}
  - {name: g08u1, start: {x_m: 1989.5, y_m: -700.2, heading: field}, altitude_m: 110}
  - {name: g08u2, start: {x_m: 1815.3, y_m: -763.6, heading: field}, altitude_m: 120}
  - {name: g08u3, start: {x_m: 1711.6, y_m: -917.3, heading: field}, altitude_m: 100}
  - {name: g08u4, start: {x_m: 1718.1, y_m: -1102.6, heading: field}, altitude_m: 110}
  - {name: g08u5, start: {x_m: 1832.2, y_m: -1248.7, heading: field}, altitude_m: 120}
  - {name: g08u6, start: {x_m: 2010.5, y_m: -1299.8, heading: field}, altitude_m: 100}
  - {name: g08u7, start: {x_m: 2184.7, y_m: -1236.4, heading: field}, altitude_m: 110}
  - {name: g08u8, start: {x_m: 2288.4, y_m: -1082.7, heading: field}, altitude_m: 120}
  - {name: g08u9, start: {x_m: 2281.9, y_m: -897.4, heading: field}, altitude_m: 100}
  - {name: g09u0, start: {x_m: 4136.2, y_m: -732.7, heading: field}, altitude_m: 100}
  - {name: g09u1, start: {x_m: 3953.1, y_m: -703.7, heading: field}, altitude_m: 110}
  - {name: g09u2, start: {x_m: 3787.9, y_m: -787.9, heading: field}, altitude_m: 120}
  - {name: g09u3, start: {x_m: 3703.7, y_m: -953.1, heading: field}, altitude_m: 100}
  - {name: g09u4, start: {x_m: 3732.7, y_m: -1136.2, heading: field}, altitude_m: 110}
  - {name: g09u5, start: {x_m: 3863.8, y_m: -1267.3, heading: field}, altitude_m: 120}
  - {name: g09u6, start: {x_m: 4046.9, y_m: -1296.3, heading: field}, altitude_m: 100}
  - {name: g09u7, start: {x_m: 4212.1, y_m: -1212.1, heading: field}, altitude_m: 110}
  - {name: g09u8, start: {x_m: 4296.3, y_m: -1046.9, heading: field}, altitude_m: 120}
  - {name: g09u9, start: {x_m: 4267.3, y_m: -863.8, heading: field}, altitude_m: 100}
  - {name: g10u0, start: {x_m: -3897.4, y_m: 1281.9, heading: field}, altitude_m: 100}
  - {name: g10u1, start: {x_m: -4082.7, y_m: 1288.4, heading: field}, altitude_m: 110}
  - {name: g10u2, start: {x_m: -4236.4, y_m: 1184.7, heading: field}, altitude_m: 120}
  - {name: g10u3, start: {x_m: -4299.8, y_m: 1010.5, heading: field}, altitude_m: 100}
  - {name: g10u4, start: {x_m: -4248.7, y_m: 832.2, heading: field}, altitude_m: 110}
  - {name: g10u5, start: {x_m: -4102.6, y_m: 718.1, heading: field}, altitude_m: 120}
  - {name: g10u6, start: {x_m: -3917.3, y_m: 711.6, heading: field}, altitude_m: 100}
  - {name: g10u7, start: {x_m: -3763.6, y_m: 815.3, heading: field}, altitude_m: 110}
  - {name: g10u8, start: {x_m: -3700.2, y_m: 989.5, heading: field}, altitude_m: 120}
  - {name: g10u9, start: {x_m: -3751.3, y_m: 1167.8, heading: field}, altitude_m: 100}
  - {name: g11u0, start: {x_m: -1932.5, y_m: 1292.3, heading: field}, altitude_m: 100}
  - {name: g11u1, start: {x_m: -2117.2, y_m: 1276.2, heading: field}, altitude_m: 110}
  - {name: g11u2, start: {x_m: -2257.2, y_m: 1154.5, heading: field}, altitude_m: 120}
  - {name: g11u3, start: {x_m: -2298.9, y_m: 973.9, heading: field}, altitude_m: 100}
  - {name: g11u4, start: {x_m: -2226.4, y_m: 803.2, heading: field}, altitude_m: 110}
  - {name: g11u5, start: {x_m: -2067.5, y_m: 707.7, heading: field}, altitude_m: 120}
  - {name: g11u6, start: {x_m: -1882.8, y_m: 723.8, heading: field}, altitude_m: 100}
  - {name: g11u7, start: {x_m: -1742.8, y_m: 845.5, heading: field}, altitude_m: 110}
  - {name: g11u8, start: {x_m: -1701.1, y_m: 1026.1, heading: field}, altitude_m: 120}
  - {name: g11u9, start: {x_m: -1773.6, y_m: 1196.8, heading: field}, altitude_m: 100}
  - {name: g12u0, start: {x_m: 31.4, y_m: 1298.4, heading: field}, altitude_m: 100}
  - {name: g12u1, start: {x_m: -150.0, y_m: 1259.8, heading: field}, altitude_m: 110}
  - {name: g12u2, start: {x_m: -274.1, y_m: 1122.0, heading: field}, altitude_m: 120}
  - {name: g12u3, start: {x_m: -293.4, y_m: 937.6, heading: field}, altitude_m: 100}
  - {name: g12u4, start: {x_m: -200.7, y_m: 777.1, heading: field}, altitude_m: 110}
  - {name: g12u5, start: {x_m: -31.4, y_m: 701.6, heading: field}, altitude_m: 120}
  - {name: g12u6, start: {x_m: 150.0, y_m: 740.2, heading: field}, altitude_m: 100}
  - {name: g12u7, start: {x_m: 274.1, y_m: 878.0, heading: field}, altitude_m: 110}
  - {name: g12u8, start: {x_m: 293.4, y_m: 1062.4, heading: field}, altitude_m: 120}
  - {name: g12u9, start: {x_m: 200.7, y_m: 1222.9, heading: field}, altitude_m: 100}
  - {name: g13u0, start: {x_m: 1994.8, y_m: 1300.0, heading: field}, altitude_m: 100}
  - {name: g13u1, start: {x_m: 1819.5, y_m: 1239.6, heading: field}, altitude_m: 110}
  - {name: g13u2, start: {x_m: 1713.1, y_m: 1087.7, heading: field}, altitude_m: 120}
  - {name: g13u3, start: {x_m: 1716.3, y_m: 902.3, heading: field}, altitude_m: 100}
  - {name: g13u4, start: {x_m: 1827.9, y_m: 754.3, heading: field}, altitude_m: 110}
  - {name: g13u5, start: {x_m: 2005.2, y_m: 700.0, heading: field}, altitude_m: 120}
  - {name: g13u6, start: {x_m: 2180.5, y_m: 760.4, heading: field}, altitude_m: 100}
  - {name: g13u7, start: {x_m: 2286.9, y_m: 912.3, heading: field}, altitude_m: 110}
  - {name: g13u8, start: {x_m: 2283.7, y_m: 1097.7, heading: field}, altitude_m: 120}
  - {name: g13u9, start: {x_m: 2172.1, y_m: 1245.7, heading: field}, altitude_m: 100}
  - {name: g14u0, start: {x_m: 3958.2, y_m: 1297.1, heading: field}, altitude_m: 100}
  - {name: g14u1, start: {x_m: 3791.6, y_m: 1215.8, heading: field}, altitude_m: 110}
  - {name: g14u2, start: {x_m: 3704.6, y_m: 1052.1, heading: field}, altitude_m: 120}
  - {name: g14u3, start: {x_m: 3730.4, y_m: 868.5, heading: field}, altitude_m: 100}
  - {name: g14u4, start: {x_m: 3859.2, y_m: 735.1, heading: field}, altitude_m: 110}
  - {name: g14u5, start: {x_m: 4041.8, y_m: 702.9, heading: field}, altitude_m: 120}
  - {name: g14u6, start: {x_m: 4208.4, y_m: 784.2, heading: field}, altitude_m: 100}
  - {name: g14u7, start: {x_m: 4295.4, y_m: 947.9, heading: field}, altitude_m: 110}
  - {name: g14u8, start: {x_m: 4269.6, y_m: 1131.5, heading: field}, altitude_m: 120}
  - {name: g14u9, start: {x_m: 4140.8, y_m: 1264.9, heading: field}, altitude_m: 100}
  - {name: g15u0, start: {x_m: -4077.6, y_m: 3289.8, heading: field}, altitude_m: 100}
  - {name: g15u1, start: {x_m: -4233.1, y_m: 3188.8, heading: field}, altitude_m: 110}
  - {name: g15u2, start: {x_m: -4299.6, y_m: 3015.7, heading: field}, altitude_m: 120}
  - {name: g15u3, start: {x_m: -4251.6, y_m: 2836.6, heading: field}, altitude_m: 100}
  - {name: g15u4, start: {x_m: -4107.5, y_m: 2719.9, heading: field}, altitude_m: 110}
  - {name: g15u5, start: {x_m: -3922.4, y_m: 2710.2, heading: field}, altitude_m: 120}
  - {name: g15u6, start: {x_m: -3766.9, y_m: 2811.2, heading: field}, altitude_m: 100}
  - {name: g15u7, start: {x_m: -3700.4, y_m: 2984.3, heading: field}, altitude_m: 110}
  - {name: g15u8, start: {x_m: -3748.4, y_m: 3163.4, heading: field}, altitude_m: 120}
  - {name: g15u9, start: {x_m: -3892.5, y_m: 3280.1, heading: field}, altitude_m: 100}
  - {name: g16u0, start: {x_m: -2112.4, y_m: 3278.2, heading: field}, altitude_m: 100}
  - {name: g16u1, start: {x_m: -2254.4, y_m: 3159.0, heading: field}, altitude_m: 110}
  - {name: g16u2, start: {x_m: -2299.3, y_m: 2979.1, heading: field}, altitude_m: 120}
  - {name: g16u3, start: {x_m: -2229.8, y_m: 2807.2, heading: field}, altitude_m: 100}
  - {name: g16u4, start: {x_m: -2072.6, y_m: 2708.9, heading: field}, altitude_m: 110}
  - {name: g16u5, start: {x_m: -1887.6, y_m: 2721.8, heading: field}, altitude_m: 120}
  - {name: g16u6, start: {x_m: -1745.6, y_m: 2841.0, heading: field}, altitude_m: 100}
  - {name: g16u7, start: {x_m: -1700.7, y_m: 3020.9, heading: field}, altitude_m: 110}
  - {name: g16u8, start: {x_m: -1770.2, y_m: 3192.8, heading: field}, altitude_m: 120}
  - {name: g16u9, start: {x_m: -1927.4, y_m: 3291.1, heading: field}, altitude_m: 100}
  - {name: g17u0, start: {x_m: -145.4, y_m: 3262.4, heading: field}, altitude_m: 100}
  - {name: g17u1, start: {x_m: -271.9, y_m: 3126.8, heading: field}, altitude_m: 110}
  - {name: g17u2, start: {x_m: -294.5, y_m: 2942.8, heading: field}, altitude_m: 120}
  - {name: g17u3, start: {x_m: -204.6, y_m: 2780.6, heading: field}, altitude_m: 100}
  - {name: g17u4, start: {x_m: -36.6, y_m: 2702.2, heading: field}, altitude_m: 110}
  - {name: g17u5, start: {x_m: 145.4, y_m: 2737.6, heading: field}, altitude_m: 120}
  - {name: g17u6, start: {x_m: 271.9, y_m: 2873.2, heading: field}, altitude_m: 100}
  - {name: g17u7, start: {x_m: 294.5, y_m: 3057.2, heading: field}, altitude_m: 110}
  - {name: g17u8, start: {x_m: 204.6, y_m: 3219.4, heading: field}, altitude_m: 120}
  - {name: g17u9, start: {x_m: 36.6, y_m: 3297.8, heading: field}, altitude_m: 100}
  - {name: g18u0, start: {x_m: 1823.7, y_m: 3242.7, heading: field}, altitude_m: 100}
  - {name: g18u1, start: {x_m: 1714.7, y_m: 3092.7, heading: field}, altitude_m: 110}
  - {name: g18u2, start: {x_m: 1714.7, y_m: 2907.3, heading: field}, altitude_m: 120}
  - {name: g18u3, start: {x_m: 1823.7, y_m: 2757.3, heading: field}, altitude_m: 100}
  - {name: g18u4, start: {x_m: 2000.0, y_m: 2700.0, heading: field}, altitude_m: 110}
  - {name: g18u5, start: {x_m: 2176.3, y_m: 2757.3, heading: field}, altitude_m: 120}
  - {name: g18u6, start: {x_m: 2285.3, y_m: 2907.3, heading: field}, altitude_m: 100}
  - {name: g18u7, start: {x_m: 2285.3, y_m: 3092.7, heading: field}, altitude_m: 110}
  - {name: g18u8, start: {x_m: 2176.3, y_m: 3242.7, heading: field}, altitude_m: 120}
  - {name: g18u9, start: {x_m: 2000.0, y_m: 3300.0, heading: field}, altitude_m: 100}
  - {name: g19u0, start: {x_m: 3795.4, y_m: 3219.4, heading: field}, altitude_m: 100}
  - {name: g19u1, start: {x_m: 3705.5, y_m: 3057.2, heading: field}, altitude_m: 110}
  - {name: g19u2, start: {x_m: 3728.1, y_m: 2873.2, heading: field}, altitude_m: 120}
  - {name: g19u3, start: {x_m: 3854.6, y_m: 2737.6, heading: field}, altitude_m: 100}
  - {name: g19u4, start: {x_m: 4036.6, y_m: 2702.2, heading: field}, altitude_m: 110}
  - {name: g19u5, start: {x_m: 4204.6, y_m: 2780.6, heading: field}, altitude_m: 120}
  - {name: g19u6, start: {x_m: 4294.5, y_m: 2942.8, heading: field}, altitude_m: 100}
  - {name: g19u7, start: {x_m: 4271.9, y_m: 3126.8, heading: field}, altitude_m: 110}
  - {name: g19u8, start: {x_m: 4145.4, y_m: 3262.4, heading: field}, altitude_m: 120}
  - {name: g19u9, start: {x_m: 3963.4, y_m: 3297.8, heading: field}, altitude_m: 100}
groups:
  - name: g00
    target: {start_m: [-4000, -3000], velocity_m_s: [0, 0]}
    vehicles: [g00u0, g00u1, g00u2, g00u3, g00u4, g00u5, g00u6, g00u7, g00u8, g00u9]
  - name: g01
    target: {start_m: [-2000, -3000], velocity_m_s: [0, 0]}
    vehicles: [g01u0, g01u1, g01u2, g01u3, g01u4, g01u5, g01u6, g01u7, g01u8, g01u9]
  - name: g02
    target: {start_m: [0, -3000], velocity_m_s: [0, 0]}
    vehicles: [g02u0, g02u1, g02u2, g02u3, g02u4, g02u5, g02u6, g02u7, g02u8, g02u9]
  - name: g03
    target: {start_m: [2000, -3000], velocity_m_s: [0, 0]}
    vehicles: [g03u0, g03u1, g03u2, g03u3, g03u4, g03u5, g03u6, g03u7, g03u8, g03u9]
  - name: g04
    target: {start_m: [4000, -3000], velocity_m_s: [0, 0]}
    vehicles: [g04u0, g04u1, g04u2, g04u3, g04u4, g04u5, g04u6, g04u7, g04u8, g04u9]
  - name: g05
    target: {start_m: [-4000, -1000], velocity_m_s: [5, 0]}
    vehicles: [g05u0, g05u1, g05u2, g05u3, g05u4, g05u5, g05u6, g05u7, g05u8, g05u9]
  - name: g06
    target: {start_m: [-2000, -1000], velocity_m_s: [5, 0]}
    vehicles: [g06u0, g06u1, g06u2, g06u3, g06u4, g06u5, g06u6, g06u7, g06u8, g06u9]
  - name: g07
    target: {start_m: [0, -1000], velocity_m_s: [5, 0]}
    vehicles: [g07u0, g07u1, g07u2, g07u3, g07u4, g07u5, g07u6, g07u7, g07u8, g07u9]
  - name: g08
    target: {start_m: [2000, -1000], velocity_m_s: [5, 0]}
    vehicles: [g08u0, g08u1, g08u2, g08u3, g08u4, g08u5, g08u6, g08u7, g08u8, g08u9]
  - name: g09
    target: {start_m: [4000, -1000], velocity_m_s: [5, 0]}
    vehicles: [g09u0, g09u1, g09u2, g09u3, g09u4, g09u5, g09u6, g09u7, g09u8, g09u9]
  - name: g10
    target: {start_m: [-4000, 1000], velocity_m_s: [0, 0]}
    vehicles: [g10u0, g10u1, g10u2, g10u3, g10u4, g10u5, g10u6, g10u7, g10u8, g10u9]
  - name: g11
    target: {start_m: [-2000, 1000], velocity_m_s: [0, 0]}
    vehicles: [g11u0, g11u1, g11u2, g11u3, g11u4, g11u5, g11u6, g11u7, g11u8, g11u9]
  - name: g12
    target: {start_m: [0, 1000], velocity_m_s: [0, 0]}
    vehicles: [g12u0, g12u1, g12u2, g12u3, g12u4, g12u5, g12u6, g12u7, g12u8, g12u9]
  - name: g13
    target: {start_m: [2000, 1000], velocity_m_s: [0, 0]}
    vehicles: [g13u0, g13u1, g13u2, g13u3, g13u4, g13u5, g13u6, g13u7, g13u8, g13u9]
  - name: g14
    target: {start_m: [4000, 1000], velocity_m_s: [0, 0]}
    vehicles: [g14u0, g14u1, g14u2, g14u3, g14u4, g14u5, g14u6, g14u7, g14u8, g14u9]
  - name: g15
    target: {start_m: [-4000, 3000], velocity_m_s: [5, 0]}
    vehicles: [g15u0, g15u1, g15u2, g15u3, g15u4, g15u5, g15u6, g15u7, g15u8, g15u9]
  - name: g16
    target: {start_m: [-2000, 3000], velocity_m_s: [5, 0]}
    vehicles: [g16u0, g16u1, g16u2, g16u3, g16u4, g16u5, g16u6, g16u7, g16u8, g16u9]
  - name: g17
    target: {start_m: [0, 3000], velocity_m_s: [5, 0]}
    vehicles: [g17u0, g17u1, g17u2, g17u3, g17u4, g17u5, g17u6, g17u7, g17u8, g17u9]
  - name: g18
    target: {start_m: [2000, 3000], velocity_m_s: [5, 0]}
    vehicles: [g18u0, g18u1, g18u2, g18u3, g18u4, g18u5, g18u6, g18u7, g18u8, g18u9]
  - name: g19
    target: {start_m: [4000, 3000], velocity_m_s: [5, 0]}
    vehicles: [g19u0, g19u1, g19u2, g19u3, g19u4, g19u5, g19u6, g19u7, g19u8, g19u9]
