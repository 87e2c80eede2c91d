"""The participant's record: the protocol, the participant folder and its ledgers, questionnaires and their texts, consent, run validity and the sample's balance. The bottom layer of study/."""
