# LASA handwriting benchmark for SEDS (issue 8): python -m eval.lasa --config configs/eval/lasa.yaml
seed: 0
n_components: 8
objective: likelihood   # likelihood | mse (with direction_weight, likelihood generalizes better: edot_test 0.098 vs 0.105)
margin: 0.02            # every lambda_max((A_k + A_k^T)/2) <= -margin (normalized units); 0.01 left random starts
                        # crawling near the attractor (NShape 58% within 10000 steps)
max_outer: 30
max_inner: 100
objective_tol: 1.0e-6
direction_weight: 1.0    # + weight * mean(1 - cos angle(f(x), x_dot)) in the objective (edot)
# shapes: defaults to the 26 single-pattern shapes (Multi_Models_* excluded)
train_demos: [1, 2, 3, 4]
test_demos: [5, 6, 7]
subsample: 2
start_sample: 20
dt: 0.01
stop_radius: 0.1
max_steps: 3000
n_random_starts: 100
box_enlarge: 0.5
converge_radius: 0.1
converge_steps: 10000
figure: true
grid: 60
threads: 1
progress: true
out_dir: runs/lasa
