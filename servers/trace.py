"""`nodrift trace CARD`: the chain behind a card, from the kkanbu consult to the next card.

consult -> proposal -> card (planning, freeze) -> jobs -> results (provenance) -> analysis rounds
(their consults) -> open question -> the cards that answer it.
"""

from __future__ import annotations

from pathlib import Path

from cards.export import stream_gap_line, sweep_line
from cards.lab_store import open_lab_store
from kkanbu.store import KkanbuStore
from navlab.lab.jobs import JobQueue


def _consult(kkanbu: KkanbuStore | None, consult_id: str | None) -> str:
    if not consult_id:
        return "no kkanbu consult"
    if kkanbu is None or not consult_id.startswith("kkanbu-"):
        return f"consult {consult_id}"
    ledger_id = int(consult_id.removeprefix("kkanbu-"))
    for name in kkanbu.profile_names(include_snapshots=True):
        for entry in kkanbu.profile(name).ledger(limit=100_000):
            if entry.id == ledger_id:
                return (f"kkanbu consult {consult_id} ({entry.role or 'unknown role'}, profile {entry.profile}, "
                        f"snapshot {str(entry.snapshot_hash)[:12]}, confidence {entry.confidence:.2f}"
                        f"{', flagged' if entry.flagged else ''}): \"{entry.question[:100]}\" -> "
                        f"\"{entry.answer[:160]}\"")
    return f"kkanbu consult {consult_id} (not in this lab's ledger)"


def trace(lab_root: str | Path, card_id: str) -> str:
    root = Path(lab_root)
    cards = open_lab_store(root)
    kkanbu = KkanbuStore(root / "kkanbu.db") if (root / "kkanbu.db").exists() else None
    queue = JobQueue(root)
    card = cards.get(card_id)
    lines = [f"# trace of {card_id} ({card.header.stream}, batch {card.header.batch}, stage {card.stage})"]
    if card.header.proposal_id:
        proposal = cards.get_proposal(card.header.proposal_id)
        lines.append(f"1. {_consult(kkanbu, proposal.consult_id)}")
        lines.append(f"2. proposal {proposal.proposal_id} by {proposal.author or 'unknown'}: \"{proposal.text[:200]}\"")
    else:
        lines.append("1-2. no proposal linked")
    design = card.design
    lines.append(f"3. card {card_id}: parent {card.header.parent}; axis "
                 f"{design.axis.name + ': ' + design.axis.from_ + ' -> ' + design.axis.to if design else '(none)'}; "
                 f"frozen {card.frozen_at or 'not yet'} (planning hash {str(card.planning_hash)[:16]}); "
                 f"result class {card.result_class}")
    jobs, _ = queue.list(card_id=card_id, limit=1000)
    for job in reversed(jobs):
        seed = (f"seeds {job.spec['seeds']}" if job.spec.get("seeds") is not None  # one train job of several seeds
                else f"seed {job.spec.get('seed', '-')}")
        lines.append(f"4. job {job.id} {job.kind} {seed}: {job.state}"
                     + (f" — {job.error}" if job.error else ""))
    for seed in card.results.seeds:
        p = seed.provenance
        lines.append(f"5. results seed {seed.seed}: composite {seed.composite:.2f} (job {p.job_id}, checkpoint "
                     f"{p.checkpoint_hash[:12]}, evaluation {p.eval_config_hash[:12]})"
                     + (f"; inference-time: frozen checkpoint of {p.frozen_checkpoint.card_id} seed "
                        f"{p.frozen_checkpoint.seed}" if p.frozen_checkpoint else ""))
    if card.results.seeds:
        lines.append(f"   sweeps: {sweep_line(card.results.sweeps)}")
        stream_cards = [cards.get(c.card_id) for c in cards.list_cards(stream=card.header.stream, limit=500).items]
        lines.append(f"   stream {card.header.stream}: "
                     f"{stream_gap_line(stream_cards, cards.get_stream(card.header.stream).anchor)}")
    if card.results.verdict:
        lines.append(f"   verdict: {card.results.verdict.verdict} — {card.results.verdict.reason}")
    for rnd in card.analysis:
        lines.append(f"6. analysis round {rnd.round}: {_consult(kkanbu, rnd.consult_id)}; probes {rnd.probes}; "
                     f"{len(rnd.findings)} finding(s)")
    if card.register_turn:
        lines.append(f"7. open question: \"{card.register_turn.open_question[:200]}\" "
                     f"({_consult(kkanbu, card.register_turn.consult_id)})")
    followers = [c.card_id for c in cards.list_cards(stream=card.header.stream, limit=500).items
                 if (cards.get(c.card_id).motivation or None) and cards.get(c.card_id).motivation.open_question_of == card_id]
    lines.append(f"8. next card(s): {', '.join(followers) or 'none yet'}")
    return "\n".join(lines)
