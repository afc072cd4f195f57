use firl::env::instructor::plan;
use firl::env::{Color, Episode, TaskSpec};
use firl::learn::skills::load_color_pool;

fn single_len(ep: &Episode, c: Color) -> usize {
    let mut layout = ep.layout();
    layout.task = Some(vec![c]);
    layout.max_steps = None;
    plan(&Episode::from_layout(&layout).unwrap())
        .map(|p| p.len())
        .unwrap_or(0)
}

fn main() {
    let dir = std::env::args().nth(1).unwrap();
    let n: usize = std::env::args()
        .nth(2)
        .unwrap_or("2000".into())
        .parse()
        .unwrap();
    let pool = load_color_pool(std::path::Path::new(&dir)).unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    // [in view, hidden+known, hidden+unknown] x (count, excess) per stage index
    let mut acc = [[(0usize, 0usize); 3]; 3];
    let mut ok = 0;
    for i in 0..n {
        let mut ep = spec.generate(4_000_000_000 + i as u64);
        while !ep.is_done() {
            let stage = ep.progress();
            let c = ep.order()[stage];
            let class = if ep.sees_door(c) {
                0
            } else if ep.door_memory().knows(c) {
                1
            } else {
                2
            };
            let opt = single_len(&ep, c);
            let start = ep.steps();
            while !ep.is_done() && ep.progress() == stage {
                let a = pool[c.index()].act_episodes(&[&ep])[0];
                ep.step(a);
            }
            if ep.progress() > stage {
                let e = &mut acc[stage][class];
                e.0 += 1;
                e.1 += (ep.steps() - start).saturating_sub(opt);
            }
        }
        ok += ep.is_success() as usize;
    }
    println!("{dir}: success {:.1}%", 100.0 * ok as f64 / n as f64);
    for (s, row) in acc.iter().enumerate() {
        let cells: Vec<String> = row
            .iter()
            .map(|(c, e)| format!("{c:5} {:.2}", *e as f64 / (*c).max(1) as f64))
            .collect();
        println!(
            "stage {s}: in-view {} | hidden-known {} | hidden-unknown {}",
            cells[0], cells[1], cells[2]
        );
    }
}
