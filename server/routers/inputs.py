"""The human's inputs: answers to pull questions, pushed statements, detection judgements.

Each returns only after its event is committed to the store (durable before acknowledged).
Each takes an optional ``Idempotency-Key`` header, kept with the event: a retry with the same
key (say, after a client timeout whose request was committed after all) returns the first
result and appends nothing.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from policies.belief.codebook import COP
from policies.belief.observation_models import Relation
from server.auth import User
from server.routers.deps import IdemKey, Session
from server.schemas import (
    AnswerIn,
    DecisionOut,
    DetectionOut,
    QuestionOut,
    SeqOut,
    StatementIn,
    StatementOut,
    Vocabulary,
)

router = APIRouter(prefix="/sessions/{session_id}", tags=["inputs"])


@router.get("/questions", response_model=list[QuestionOut])
def questions(session: Session, _: User) -> list[dict[str, Any]]:
    return session.questions()


@router.post("/questions/{question_id}/answer", response_model=SeqOut)
def answer(session: Session, question_id: str, body: AnswerIn, role: User,
           idem_key: IdemKey = None) -> dict[str, int]:
    return {"seq": session.answer(question_id, body.answer, f"human:{role.value}", idem_key)}


@router.get("/vocabulary", response_model=Vocabulary)
def vocabulary(session: Session, _: User) -> dict[str, list[str]]:
    w = session.world
    return {"targets": ["robber"], "relations": [r.value for r in Relation],
            "rooms": list(w.room_names()), "objects": [o.name for o in w.objects], "cop": [COP]}


@router.post("/statements", response_model=StatementOut)
def statement(session: Session, body: StatementIn, role: User,
              idem_key: IdemKey = None) -> dict[str, Any]:
    seq, text = session.statement(body.positive, body.relation, body.reference,
                                  f"human:{role.value}", idem_key)
    return {"seq": seq, "text": text}


@router.get("/detections", response_model=list[DetectionOut])
def detections(session: Session, _: User) -> list[dict[str, Any]]:
    return session.detections()


@router.post("/detections/{seq}/confirm", response_model=DecisionOut)
def confirm(session: Session, seq: int, role: User, idem_key: IdemKey = None) -> dict[str, Any]:
    out, captured = session.decide_detection(seq, True, f"human:{role.value}", idem_key)
    return {"seq": out, "captured": captured}


@router.post("/detections/{seq}/reject", response_model=DecisionOut)
def reject(session: Session, seq: int, role: User, idem_key: IdemKey = None) -> dict[str, Any]:
    out, captured = session.decide_detection(seq, False, f"human:{role.value}", idem_key)
    return {"seq": out, "captured": captured}
