//! Gradient-boosted regression trees, written for our estimator (crate::
//! closing): on a few thousand tabular rows of a couple of hundred inputs
//! they beat an MLP of the paper's size by a wide margin (docs/estimators.md
//! has the comparison).
//!
//! Histogram-based and leaf-wise, as LightGBM and scikit-learn's
//! HistGradientBoosting grow them: inputs are cut at up to `bins` quantile
//! edges of the training rows; each tree grows by splitting the leaf with
//! the largest gain until `leaves` leaves; leaf values are Newton steps
//! -G / (H + l2) shrunk by the learning rate. Two losses: squared error
//! (one output, the expected count) and softmax cross-entropy (one tree per
//! class per round, calibrated class probabilities). Rounds stop early
//! when the validation loss has not improved for `patience` rounds; the
//! best round count is kept. No sampling: the same rows give the same
//! model bit for bit. Prediction walks the trees on the raw values, so a
//! model predicts the same wherever it runs.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GbdtConfig {
    pub rounds: usize,
    pub learning_rate: f64,
    pub leaves: usize,
    pub min_leaf: usize,
    pub l2: f64,
    pub bins: usize,
    pub patience: usize,
}

impl Default for GbdtConfig {
    fn default() -> Self {
        GbdtConfig {
            rounds: 500,
            learning_rate: 0.1,
            leaves: 15,
            min_leaf: 20,
            l2: 1.0,
            bins: 64,
            patience: 30,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    Squared,
    /// Softmax over this many classes.
    Softmax(usize),
}

impl Loss {
    fn outputs(self) -> usize {
        match self {
            Loss::Squared => 1,
            Loss::Softmax(k) => k,
        }
    }
}

/// A split node (`feature` < `threshold` goes left) or a leaf.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Node {
    Split {
        feature: u32,
        threshold: f32,
        left: u32,
        right: u32,
    },
    Leaf(f64),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tree {
    pub nodes: Vec<Node>,
}

impl Tree {
    pub fn predict(&self, x: &[f32]) -> f64 {
        let mut i = 0;
        loop {
            match &self.nodes[i] {
                Node::Leaf(v) => return *v,
                Node::Split {
                    feature,
                    threshold,
                    left,
                    right,
                } => {
                    // NaN goes right: it is never below a threshold.
                    i = if x[*feature as usize] < *threshold {
                        *left as usize
                    } else {
                        *right as usize
                    };
                }
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gbdt {
    pub loss: Loss,
    pub inputs: usize,
    /// The starting score of each output.
    pub base: Vec<f64>,
    /// rounds x outputs.
    pub trees: Vec<Vec<Tree>>,
    /// Training and validation loss after each round grown.
    pub train_loss: Vec<f64>,
    pub validation_loss: Vec<f64>,
}

/// Quantile cut points of each input over the training rows.
fn edges(rows: &[Vec<f32>], bins: usize) -> Vec<Vec<f32>> {
    let k = rows[0].len();
    (0..k)
        .map(|j| {
            let mut v: Vec<f32> = rows
                .iter()
                .map(|r| r[j])
                .filter(|v| v.is_finite())
                .collect();
            v.sort_by(f32::total_cmp);
            v.dedup();
            if v.len() <= 1 {
                return Vec::new();
            }
            let cuts = (bins - 1).min(v.len() - 1);
            let mut e: Vec<f32> = (1..=cuts)
                .map(|c| {
                    // Midway between neighbouring distinct values.
                    let i = c * (v.len() - 1) / (cuts + 1);
                    (v[i] + v[(i + 1).min(v.len() - 1)]) / 2.0
                })
                .collect();
            e.dedup();
            e
        })
        .collect()
}

fn bin_of(edges: &[f32], v: f32) -> u8 {
    if !v.is_finite() {
        return edges.len() as u8;
    }
    edges.partition_point(|e| *e <= v) as u8
}

struct Leaf {
    rows: Vec<u32>,
    /// The best split: (gain, feature, bin: rows with bin <= it go left).
    best: Option<(f64, usize, usize)>,
    g: f64,
    h: f64,
}

/// Grows one tree on gradients `g` and hessians `h`; `binned[f][row]` is
/// row's bin of input f (column-major: each feature's scan stays in one
/// small array).
fn grow(binned: &[Vec<u8>], edges: &[Vec<f32>], g: &[f64], h: &[f64], cfg: &GbdtConfig) -> Tree {
    let features = edges.len();
    let find = |rows: &[u32]| -> Leaf {
        let (gs, hs) = rows.iter().fold((0.0, 0.0), |(a, b), &r| {
            (a + g[r as usize], b + h[r as usize])
        });
        let parent = gs * gs / (hs + cfg.l2);
        let mut best: Option<(f64, usize, usize)> = None;
        if rows.len() >= 2 * cfg.min_leaf {
            let mut hist = vec![(0.0f64, 0.0f64, 0u32); cfg.bins + 1];
            for f in 0..features {
                let nb = edges[f].len() + 1;
                if nb < 2 {
                    continue;
                }
                hist[..nb].fill((0.0, 0.0, 0));
                let col = &binned[f];
                for &r in rows {
                    let b = col[r as usize] as usize;
                    let e = &mut hist[b];
                    e.0 += g[r as usize];
                    e.1 += h[r as usize];
                    e.2 += 1;
                }
                let (mut gl, mut hl, mut nl) = (0.0, 0.0, 0u32);
                for (b, e) in hist[..nb - 1].iter().enumerate() {
                    gl += e.0;
                    hl += e.1;
                    nl += e.2;
                    let nr = rows.len() as u32 - nl;
                    if (nl as usize) < cfg.min_leaf || (nr as usize) < cfg.min_leaf {
                        continue;
                    }
                    let (gr, hr) = (gs - gl, hs - hl);
                    let gain = gl * gl / (hl + cfg.l2) + gr * gr / (hr + cfg.l2) - parent;
                    if gain > 1e-12 && best.is_none_or(|b| gain > b.0) {
                        best = Some((gain, f, b));
                    }
                }
            }
        }
        Leaf {
            rows: rows.to_vec(),
            best,
            g: gs,
            h: hs,
        }
    };
    let all: Vec<u32> = (0..g.len() as u32).collect();
    // Leaves being grown, each with the node index it will fill.
    let mut nodes = vec![Node::Leaf(0.0)];
    let mut open: Vec<(usize, Leaf)> = vec![(0, find(&all))];
    let mut leaves = 1;
    while leaves < cfg.leaves {
        let Some(k) = open
            .iter()
            .enumerate()
            .filter(|(_, (_, l))| l.best.is_some())
            .max_by(|a, b| a.1 .1.best.unwrap().0.total_cmp(&b.1 .1.best.unwrap().0))
            .map(|(k, _)| k)
        else {
            break;
        };
        let (node, leaf) = open.swap_remove(k);
        let (_, f, b) = leaf.best.unwrap();
        let (l, r): (Vec<u32>, Vec<u32>) = leaf
            .rows
            .iter()
            .partition(|&&row| (binned[f][row as usize] as usize) <= b);
        let (li, ri) = (nodes.len(), nodes.len() + 1);
        nodes.push(Node::Leaf(0.0));
        nodes.push(Node::Leaf(0.0));
        nodes[node] = Node::Split {
            feature: f as u32,
            threshold: edges[f][b],
            left: li as u32,
            right: ri as u32,
        };
        open.push((li, find(&l)));
        open.push((ri, find(&r)));
        leaves += 1;
    }
    for (node, leaf) in open {
        nodes[node] = Node::Leaf(-cfg.learning_rate * leaf.g / (leaf.h + cfg.l2));
    }
    Tree { nodes }
}

fn softmax(scores: &[f64]) -> Vec<f64> {
    let m = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = scores.iter().map(|s| (s - m).exp()).collect();
    let z: f64 = e.iter().sum();
    e.iter().map(|v| v / z).collect()
}

/// Mean loss of `scores` (rows x outputs) against targets.
fn mean_loss(loss: Loss, scores: &[Vec<f64>], y: &[f64]) -> f64 {
    let n = scores.len().max(1) as f64;
    match loss {
        Loss::Squared => {
            scores
                .iter()
                .zip(y)
                .map(|(s, y)| (s[0] - y).powi(2))
                .sum::<f64>()
                / n
        }
        Loss::Softmax(_) => {
            scores
                .iter()
                .zip(y)
                .map(|(s, y)| -softmax(s)[*y as usize].max(1e-15).ln())
                .sum::<f64>()
                / n
        }
    }
}

impl Gbdt {
    /// Fits on `x`/`y` (for softmax, y holds class indices), stopping on
    /// the validation loss; `init` continues boosting a model (transfer:
    /// its trees stay, new ones fit what it gets wrong on these rows).
    pub fn fit(
        loss: Loss,
        x: &[Vec<f32>],
        y: &[f64],
        validation: (&[Vec<f32>], &[f64]),
        cfg: &GbdtConfig,
        init: Option<&Gbdt>,
        on_round: &mut dyn FnMut(usize, f64),
    ) -> Result<Gbdt, String> {
        if x.is_empty() || x.len() != y.len() {
            return Err(format!(
                "need rows with one target each ({} and {})",
                x.len(),
                y.len()
            ));
        }
        let inputs = x[0].len();
        if let Some(i) = init {
            if i.inputs != inputs || i.loss != loss {
                return Err(format!(
                    "the source model takes {} inputs with {:?} loss, the data {inputs} with {loss:?}",
                    i.inputs, i.loss
                ));
            }
        }
        let k = loss.outputs();
        let base: Vec<f64> = match (init, loss) {
            (Some(i), _) => i.base.clone(),
            (None, Loss::Squared) => vec![y.iter().sum::<f64>() / y.len() as f64],
            (None, Loss::Softmax(c)) => (0..c)
                .map(|j| {
                    let p = (y.iter().filter(|v| **v as usize == j).count() as f64 + 1.0)
                        / (y.len() + c) as f64;
                    p.ln()
                })
                .collect(),
        };
        let mut model = Gbdt {
            loss,
            inputs,
            base,
            trees: init.map_or_else(Vec::new, |i| i.trees.clone()),
            train_loss: Vec::new(),
            validation_loss: Vec::new(),
        };
        let edges = edges(x, cfg.bins.clamp(2, 255));
        let binned: Vec<Vec<u8>> = edges
            .iter()
            .enumerate()
            .map(|(f, e)| x.iter().map(|r| bin_of(e, r[f])).collect())
            .collect();
        let mut scores: Vec<Vec<f64>> = x.iter().map(|r| model.scores(r)).collect();
        let (vx, vy) = validation;
        let mut vscores: Vec<Vec<f64>> = vx.iter().map(|r| model.scores(r)).collect();
        let kept = model.trees.len();
        let (mut best, mut best_rounds, mut since) = (f64::INFINITY, kept, 0);
        let (mut g, mut h) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        for round in 0..cfg.rounds {
            let mut trees = Vec::with_capacity(k);
            let probs: Vec<Vec<f64>> = match loss {
                Loss::Softmax(_) => scores.iter().map(|s| softmax(s)).collect(),
                Loss::Squared => Vec::new(),
            };
            // Output `out` of row `i`: indices, not an iterator, read clearer.
            #[allow(clippy::needless_range_loop)]
            for out in 0..k {
                for i in 0..x.len() {
                    match loss {
                        Loss::Squared => {
                            g[i] = scores[i][0] - y[i];
                            h[i] = 1.0;
                        }
                        Loss::Softmax(_) => {
                            let p = probs[i][out];
                            g[i] = p - (y[i] as usize == out) as u8 as f64;
                            h[i] = (p * (1.0 - p)).max(1e-6);
                        }
                    }
                }
                trees.push(grow(&binned, &edges, &g, &h, cfg));
            }
            for (s, r) in scores.iter_mut().zip(x) {
                for (o, t) in trees.iter().enumerate() {
                    s[o] += t.predict(r);
                }
            }
            for (s, r) in vscores.iter_mut().zip(vx) {
                for (o, t) in trees.iter().enumerate() {
                    s[o] += t.predict(r);
                }
            }
            model.trees.push(trees);
            let tl = mean_loss(loss, &scores, y);
            model.train_loss.push(tl);
            on_round(round, tl);
            if vx.is_empty() {
                best_rounds = model.trees.len();
                continue;
            }
            let vl = mean_loss(loss, &vscores, vy);
            model.validation_loss.push(vl);
            if vl < best - 1e-9 {
                (best, best_rounds, since) = (vl, model.trees.len(), 0);
            } else {
                since += 1;
                if since >= cfg.patience {
                    break;
                }
            }
        }
        model.trees.truncate(best_rounds);
        Ok(model)
    }

    /// The raw scores of one row (one per output).
    pub fn scores(&self, x: &[f32]) -> Vec<f64> {
        let mut s = self.base.clone();
        for round in &self.trees {
            for (o, t) in round.iter().enumerate() {
                s[o] += t.predict(x);
            }
        }
        s
    }

    /// [`Gbdt::scores`] of many rows, tree by tree: each tree is walked
    /// for every row while it is in cache (row by row, the whole forest
    /// streamed through the cache for each row). Each row's scores add the
    /// same leaves in the same order as one row alone: the same bits.
    pub fn scores_many<R: AsRef<[f32]>>(&self, rows: &[R]) -> Vec<Vec<f64>> {
        let mut s: Vec<Vec<f64>> = rows.iter().map(|_| self.base.clone()).collect();
        for round in &self.trees {
            for (o, t) in round.iter().enumerate() {
                for (s, x) in s.iter_mut().zip(rows) {
                    s[o] += t.predict(x.as_ref());
                }
            }
        }
        s
    }

    /// [`Gbdt::predict`] of many rows (the same bits as one at a time).
    pub fn predict_many<R: AsRef<[f32]>>(&self, rows: &[R]) -> Vec<Vec<f64>> {
        let s = self.scores_many(rows);
        match self.loss {
            Loss::Squared => s,
            Loss::Softmax(_) => s.iter().map(|s| softmax(s)).collect(),
        }
    }

    /// Squared loss: the prediction; softmax: the class probabilities.
    pub fn predict(&self, x: &[f32]) -> Vec<f64> {
        let s = self.scores(x);
        match self.loss {
            Loss::Squared => s,
            Loss::Softmax(_) => softmax(&s),
        }
    }
}
